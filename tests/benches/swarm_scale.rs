//! The whole stack at 10, 100, 300 and 1000 simulated robots on this host: the simulator
//! node in real time at 10 Hz (Navigation, the arena grown with the team), the policy
//! server with the bundled MAPPO model, every robot's runtime with its safety filter, all
//! robots' runtimes over one Zenoh session (`run_fleet`, as `hcswarm runtime --robots`).
//!
//! Each team size runs in a child process of its own (this binary again), so memory and
//! threads do not carry over. Figures per size: sense -> wheels p50 / p99 (the runtimes'
//! `total` stage: percept stamp to wheel command out, merged over every robot), the share of
//! robot-ticks stopped (no action within the 50 ms deadline, or no fresh percept), over the
//! whole run and after its first 2 s (the start-up, while Zenoh builds the routes of every
//! new key: each robot's status, sent once a second, says how many it had stopped by
//! then), the node's late ticks (a robot's command missing when the tick came), collisions,
//! CPU in cores (of this host's), resident memory per robot (the process's growth from before the
//! stack starts, over the team), and messages per second (percepts, observations,
//! actions and wheel commands counted from the reports, plus the node's states).
//!
//! Run with: `cargo bench -p hcswarm-tests --bench swarm_scale`
//! (`HCSWARM_SCALE_ROBOTS=10,100` picks the sizes, `HCSWARM_SCALE_SECONDS` the seconds of
//! control per size, 30 by default).

use hcswarm_core::Task;
use hcswarm_runtime::Stage;
use hcswarm_stack::{Sessions, StackBuilder};
use hcswarm_task::TaskConfig;
use hdrhistogram::Histogram;
use std::collections::HashMap;
use std::path::Path;
use std::time::{Duration, Instant};

const SWARM: &str = "scale";
const CHILD_ENV: &str = "HCSWARM_SCALE_CHILD";

fn main() {
    if let Ok(n) = std::env::var(CHILD_ENV) {
        child(n.parse().expect("a robot count"));
        return;
    }
    let sizes: Vec<usize> = std::env::var("HCSWARM_SCALE_ROBOTS")
        .unwrap_or_else(|_| "10,100,300,1000".into())
        .split(',')
        .map(|s| s.trim().parse().expect("robot counts"))
        .collect();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "swarm_scale: {} s of control per size, {cores} cores",
        seconds()
    );
    println!(
        "| robots | ticks | sense->wheels p50 | p99 | stopped robot-ticks | after the first 2 s | late node ticks | collisions | CPU (cores) | RSS per robot | messages/s |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    let mut stages = Vec::new();
    for n in sizes {
        let out = std::process::Command::new(std::env::current_exe().unwrap())
            .env(CHILD_ENV, n.to_string())
            .stderr(std::process::Stdio::inherit())
            .output()
            .expect("running a size");
        let text = String::from_utf8_lossy(&out.stdout);
        match text.lines().find(|l| l.starts_with('|')) {
            Some(row) if out.status.success() => println!("{row}"),
            _ => println!("| {n} | failed: {} |", text.trim()),
        }
        stages.extend(
            text.lines()
                .filter_map(|l| l.strip_prefix(STAGES))
                .map(str::to_owned),
        );
    }
    // Where the time goes: each stage of the runtimes' loop, merged over every robot.
    println!();
    println!(
        "| robots |{}",
        Stage::ALL
            .map(|s| format!(" {} p50 / p99 |", s.name()))
            .concat()
    );
    println!("|---|{}", "---|".repeat(Stage::ALL.len()));
    for row in stages {
        println!("{row}");
    }
}

/// Ticks of the start-up (2 s at 10 Hz), counted apart from the steady state.
const START_UP_TICKS: u64 = 20;

/// Marks the child's line of per-stage latencies.
const STAGES: &str = "stages:";

fn seconds() -> u64 {
    std::env::var("HCSWARM_SCALE_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(30)
}

/// User and system CPU time of this process.
fn cpu_time() -> Duration {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap();
    let fields: Vec<&str> = stat[stat.rfind(')').unwrap() + 2..].split(' ').collect();
    // utime and stime, fields 14 and 15 of proc(5), in clock ticks of 1/100 s.
    let ticks: u64 = fields[11].parse::<u64>().unwrap() + fields[12].parse::<u64>().unwrap();
    Duration::from_millis(ticks * 10)
}

/// Resident memory of this process, bytes.
fn rss() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    let line = status.lines().find(|l| l.starts_with("VmRSS:")).unwrap();
    line.split_whitespace()
        .nth(1)
        .unwrap()
        .parse::<u64>()
        .unwrap()
        * 1024
}

fn child(n: usize) {
    let ticks = seconds() * 10;
    let mut task = TaskConfig::new(Task::Navigation, n);
    task.episode_limit = ticks as u32;
    let before = rss();
    let mut stack = StackBuilder::new(SWARM, task.clone())
        .bundle(Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/mappo-navigation-3/3"))
        .real_time(true)
        .sessions(Sessions::Shared)
        .sim_config(|node| node.ready_timeout = Duration::from_secs(120))
        .runtime_config(|config| config.policy_timeout = Duration::from_secs(120))
        .start()
        .unwrap();
    let tap = stack.tap();
    // Steady state: from the tenth tick to the end of the episode.
    tap.wait_for(Duration::from_secs(180), |s| {
        s.states >= 10 || !s.episodes.is_empty()
    });
    let (cpu0, t0, resident) = (cpu_time(), Instant::now(), rss());
    // The first 2 s of ticks: what every robot had stopped by then, by the first status
    // each sent after them (one a second each).
    tap.wait_for(Duration::from_secs(180), |s| {
        s.states >= START_UP_TICKS || !s.episodes.is_empty()
    });
    tap.wait_for(Duration::from_secs(5), |s| {
        s.statuses.len() == n && s.statuses.values().all(|st| st.ticks >= START_UP_TICKS)
    });
    let start_up: HashMap<String, (u64, u64)> = tap.with(|s| {
        s.statuses
            .iter()
            .map(|(r, st)| (r.clone(), (st.ticks, st.stopped_ticks)))
            .collect()
    });
    let node_report = stack.wait_world().expect("the node runs");
    let steady = (cpu_time() - cpu0, t0.elapsed(), resident);
    let outcomes = stack.shutdown().unwrap().robots;

    let mut total =
        Histogram::<u64>::new_with_bounds(1, 60_000_000, hcswarm_runtime::SIGNIFICANT_FIGURES)
            .unwrap();
    let mut per_stage = Stage::ALL.map(|_| total.clone());
    let (mut robot_ticks, mut stopped, mut failed) = (0u64, 0u64, 0usize);
    let (mut later_ticks, mut later_stopped) = (0u64, 0u64);
    for outcome in &outcomes {
        match (&outcome.result, &outcome.latencies) {
            (Ok(report), Some(latencies)) => {
                robot_ticks += report.ticks;
                stopped += report.stopped_ticks + report.sense_failures;
                // A robot without a status by then counts whole; its sensing failures (a
                // status does not count them) all count as later, so this share is an upper
                // bound.
                let (ticks0, stopped0) = start_up.get(&outcome.robot).copied().unwrap_or((0, 0));
                later_ticks += report.ticks.saturating_sub(ticks0);
                later_stopped +=
                    report.stopped_ticks.saturating_sub(stopped0) + report.sense_failures;
                total.add(latencies.histogram(Stage::Total)).unwrap();
                for (h, stage) in per_stage.iter_mut().zip(Stage::ALL) {
                    h.add(latencies.histogram(stage)).unwrap();
                }
            }
            _ => failed += 1,
        }
    }
    assert_eq!(failed, 0, "every robot ran");
    let episode = &node_report.episodes[0];
    let (cpu, wall, resident) = steady;
    let node_ticks = u64::from(episode.steps);
    // Percept, observation, action and wheel command per robot-tick, a state per tick.
    let messages = (node_ticks * n as u64 + 3 * robot_ticks + node_ticks) as f64;
    let run_s = node_ticks as f64 * f64::from(task.control_period_s);
    println!(
        "| {n} | {node_ticks} | {:.1} ms | {:.1} ms | {:.3} % | {:.3} % | {} | {} | {:.2} | {:.0} KiB | {:.0} |",
        total.value_at_quantile(0.5) as f64 / 1000.0,
        total.value_at_quantile(0.99) as f64 / 1000.0,
        100.0 * stopped as f64 / robot_ticks.max(1) as f64,
        100.0 * later_stopped as f64 / later_ticks.max(1) as f64,
        node_report.late_ticks,
        episode.collisions,
        cpu.as_secs_f64() / wall.as_secs_f64(),
        resident.saturating_sub(before) as f64 / 1024.0 / n as f64,
        messages / run_s,
    );
    let ms = |h: &Histogram<u64>, q: f64| h.value_at_quantile(q) as f64 / 1000.0;
    println!(
        "{STAGES}| {n} |{}",
        per_stage
            .iter()
            .map(|h| format!(" {:.2} / {:.2} ms |", ms(h, 0.5), ms(h, 0.99)))
            .collect::<String>()
    );
}
