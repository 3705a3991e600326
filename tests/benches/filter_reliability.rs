//! Safety-filter reliability in closed loop: antipodal ring swaps (every robot delivered?
//! what does the deadlock rule cost?) and adversarial crowds at N = 10 (contacts, robots
//! left stuck while an escape existed).
//!
//! Run with: `cargo bench -p hcswarm-tests --bench filter_reliability`
//! (`HCSWARM_BENCH_ONLY=packed` runs only the packed crowds of 40;
//! `HCSWARM_BENCH_EPISODES` sets the adversarial episode count, default 10 000;
//! `HCSWARM_SIDESTEP_DEG` and `HCSWARM_STALL_FRACTION` override the deadlock rule's angle and
//! threshold, for sweeps).

use hcswarm_core::{Calibration, Point};
use hcswarm_safety::SafetyConfig;
use hcswarm_tests::scenes::{adversarial_starts, go_to_goal, ring_swap};
use std::time::Instant;

/// Ring radius that keeps `n` robots inside each other's safe set at the start.
fn ring_radius(n: usize) -> f32 {
    match n {
        0..=5 => 0.3,
        6..=10 => 0.4,
        _ => 0.7,
    }
}

fn main() {
    let episodes: u64 = std::env::var("HCSWARM_BENCH_EPISODES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(10_000);
    let mut safety = SafetyConfig::default();
    if let Some(deg) = std::env::var("HCSWARM_SIDESTEP_DEG")
        .ok()
        .and_then(|s| s.parse::<f32>().ok())
    {
        safety.sidestep_angle_rad = deg.to_radians();
    }
    if let Some(f) = std::env::var("HCSWARM_STALL_FRACTION")
        .ok()
        .and_then(|s| s.parse::<f32>().ok())
    {
        safety.stall_fraction = f;
    }
    let top_speed = Calibration::E_PUCK2.top_speed();

    packed_crowds(&safety);
    if std::env::var("HCSWARM_BENCH_ONLY").is_ok_and(|s| s == "packed") {
        return;
    }

    println!("## Antipodal ring swaps, at most 400 steps at 10 Hz");
    println!();
    println!(
        "| N | radius | noise | variants | all delivered | steps to last arrival (mean, max) | straight-line steps | min projected distance (m) | sidesteps |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for n in [5, 10, 20] {
        for noise in [0.0, 0.001, 0.01] {
            let variants = if noise == 0.0 { 1 } else { 20 };
            let radius = ring_radius(n);
            let mut delivered = 0;
            let mut last = Vec::new();
            let mut min_d = f32::INFINITY;
            let mut sidesteps = 0;
            for seed in 0..variants {
                let (starts, goals) = ring_swap(n, radius, noise, seed);
                let out = go_to_goal(&safety, &starts, &|i, _| goals[i], 400, true, 3.0);
                if let Some(s) = out.all_arrived() {
                    delivered += 1;
                    last.push(s);
                }
                min_d = min_d.min(out.min_projected_distance);
                sidesteps += out.sidesteps;
            }
            let straight = (2.0 * radius / top_speed / 0.1).ceil();
            let mean = last.iter().sum::<u32>() as f32 / last.len().max(1) as f32;
            println!(
                "| {n} | {radius} | {noise} | {variants} | {delivered}/{variants} | {mean:.0}, {} | {straight:.0} | {min_d:.4} | {sidesteps} |",
                last.iter().max().copied().unwrap_or(0)
            );
        }
    }
    println!();
    println!(
        "Pair safety distance between projected points: {:.3} m",
        safety.pair_safety_distance()
    );
    println!();

    println!("## Adversarial crowds, N = 10, 100 steps, {episodes} episodes per command");
    println!();
    println!(
        "| command | filter | contacts (pair-steps) | episodes with contact | braking calls | longest missed escape (ticks) | wall time (s) |"
    );
    println!("|---|---|---|---|---|---|---|");
    let n = 10;
    let half = 1.0;
    for (name, centre) in [
        ("all at the centre", true),
        ("all at the robot opposite", false),
    ] {
        for filtered in [true, false] {
            let started = Instant::now();
            let (mut contacts, mut hit, mut brakes, mut missed) = (0, 0, 0, 0);
            let runs = if filtered {
                episodes
            } else {
                episodes.min(1000)
            };
            for seed in 0..runs {
                let starts = adversarial_starts(n, seed, half);
                let goal = |i: usize, robots: &[hcswarm_sim::RobotBody]| {
                    if centre {
                        Point::origin()
                    } else {
                        robots[(i + n / 2) % n].position()
                    }
                };
                let out = go_to_goal(&safety, &starts, &goal, 100, filtered, half);
                contacts += out.contacts;
                hit += (out.contacts > 0) as u32;
                brakes += out.brakes;
                missed = missed.max(out.longest_missed_escape);
                if out.longest_missed_escape > 20 {
                    eprintln!(
                        "{name}: seed {seed} left a robot {} ticks",
                        out.longest_missed_escape
                    );
                }
            }
            println!(
                "| {name} | {} | {contacts} | {hit}/{runs} | {brakes} | {missed} | {:.1} |",
                if filtered { "on" } else { "off" },
                started.elapsed().as_secs_f64()
            );
        }
    }
}

/// 40 robots packed closer than the safety distance, all told to drive at full speed to the
/// centre (which they cannot all reach): how often the filter brakes, holds or leaves a
/// robot jammed, and whether the team settles or circles, with and without the deadlock
/// rule's hysteresis.
fn packed_crowds(safety: &SafetyConfig) {
    let (n, steps, seeds) = (40, 300u32, 4u64);
    let top = Calibration::E_PUCK2.top_speed() * hcswarm_tests::scenes::CONTROL_PERIOD_S;
    println!("## Packed crowds: {n} robots to the centre, {steps} steps, {seeds} seeds per arena");
    println!();
    println!(
        "| arena half-side (m) | hysteresis | robot-ticks | braking | holding | jammed | settled | contacts | speed over the last 50 steps (of the top) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for half in [0.6f32, 0.45, 0.4] {
        for hysteresis in [true, false] {
            let config = SafetyConfig {
                sidestep_patience_ticks: if hysteresis {
                    safety.sidestep_patience_ticks
                } else {
                    0
                },
                ..safety.clone()
            };
            let (mut brakes, mut holds, mut jammed, mut settled, mut contacts) = (0, 0, 0, 0, 0);
            let mut late = 0.0;
            for seed in 0..seeds {
                let starts = adversarial_starts(n, seed, half);
                let out = go_to_goal(&config, &starts, &|_, _| Point::origin(), steps, true, half);
                brakes += out.brakes;
                holds += out.holds;
                jammed += out.jammed;
                settled += out.settled;
                contacts += out.contacts;
                let tail = &out.travel_per_step[out.travel_per_step.len().saturating_sub(50)..];
                late += tail.iter().sum::<f32>() / (tail.len() * n) as f32 / top;
            }
            let ticks = f64::from(steps) * (n as u64 * seeds) as f64;
            let pct = |c: u32| format!("{:.2} %", 100.0 * f64::from(c) / ticks);
            println!(
                "| {half} | {} | {ticks} | {} | {} | {} | {} | {contacts} | {:.3} |",
                if hysteresis { "on" } else { "off" },
                pct(brakes),
                pct(holds),
                pct(jammed),
                pct(settled),
                late / seeds as f32
            );
        }
    }
    println!();
}
