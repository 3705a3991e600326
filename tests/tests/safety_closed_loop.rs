//! The safety filter on every robot of a team, in closed loop with the simulator's
//! dynamics: adversarial crowds never touch, robots started inside each other's margins
//! get free, and antipodal ring swaps deliver every robot (no deadlock).

use hcswarm_core::{Point, pose};
use hcswarm_safety::SafetyConfig;
use hcswarm_sim::RobotBody;
use hcswarm_tests::scenes::{adversarial_starts, go_to_goal, ring_swap};

#[test]
fn adversarial_crowds_never_touch_with_the_filter_and_do_without() {
    let safety = SafetyConfig::default();
    let n = 10;
    for centre in [true, false] {
        let goal = |i: usize, robots: &[RobotBody]| {
            if centre {
                Point::origin()
            } else {
                robots[(i + n / 2) % n].position()
            }
        };
        let (mut with, mut without, mut missed) = (0, 0, 0);
        for seed in 0..12 {
            let starts = adversarial_starts(n, seed, 1.0);
            let out = go_to_goal(&safety, &starts, &goal, 150, true, 1.0);
            with += out.contacts;
            missed = missed.max(out.longest_missed_escape);
            without += go_to_goal(&safety, &starts, &goal, 150, false, 1.0).contacts;
        }
        println!("centre {centre}: {with} contacts with the filter, {without} without");
        assert_eq!(with, 0, "collisions despite the filter");
        assert_eq!(missed, 0, "a robot was left inside a margin it could leave");
        assert!(
            without > 0,
            "the scene must be dangerous without the filter"
        );
    }
}

#[test]
fn robots_started_inside_the_margin_end_free_and_untouched() {
    let safety = SafetyConfig::default();
    let r = safety.body_radius_m;
    // Pairs and a triple deep inside each other's margins, one in exact contact, each told
    // to drive into its partner: the filter alone must part them and keep them apart.
    let starts = [
        pose(0.0, 0.0, 0.0),
        pose(2.0 * r, 0.0, std::f32::consts::PI),
        pose(0.5, 0.5, 1.0),
        pose(0.5 + 0.1, 0.5, 2.0),
        pose(0.5, 0.5 + 0.09, -1.0),
        pose(-0.5, -0.5, 0.3),
        pose(-0.5 + 0.12, -0.5, 0.3),
    ];
    let partner = [1, 0, 3, 4, 2, 6, 5];
    let into = |i: usize, robots: &[RobotBody]| robots[partner[i]].position();
    let out = go_to_goal(&safety, &starts, &into, 150, true, 1.0);
    assert!(out.first_projected_distance < 0.5 * safety.pair_safety_distance());
    assert_eq!(out.contacts, 0);
    assert_eq!(out.brakes, 0);
    assert_eq!(out.longest_missed_escape, 0);
    // Every pair ends outside the pair distance, less the discrete-time slack of 1 mm.
    assert!(
        out.last_projected_distance >= safety.pair_safety_distance() - 0.001,
        "{out:?}"
    );
}

/// Every robot of every ring swap reaches its goal within `steps`, with no contact and no
/// pair of projected points more than 2 mm inside the safety distance.
fn ring_swaps_deliver(n: usize, radius: f32, steps: u32) {
    let safety = SafetyConfig::default();
    for (noise, seed) in [(0.0, 0), (0.001, 1), (0.01, 2), (0.01, 3)] {
        let (starts, goals) = ring_swap(n, radius, noise, seed);
        let out = go_to_goal(&safety, &starts, &|i, _| goals[i], steps, true, 3.0);
        let last = out.all_arrived();
        println!(
            "N={n} noise {noise}: last arrival {last:?}, min distance {:.4} m",
            out.min_projected_distance
        );
        assert!(
            last.is_some(),
            "N={n} noise {noise} seed {seed}: {:?}",
            out.arrivals
        );
        assert_eq!(out.contacts, 0);
        assert!(out.min_projected_distance >= safety.pair_safety_distance() - 0.002);
        // Without the deadlock rule the same scene stalls for good.
        let off = SafetyConfig {
            stall_fraction: 0.0,
            ..SafetyConfig::default()
        };
        let stuck = go_to_goal(&off, &starts, &|i, _| goals[i], steps, true, 3.0);
        assert!(
            stuck.all_arrived().is_none(),
            "N={n}: the scene must deadlock without the rule"
        );
    }
}

#[test]
fn ring_swap_of_five_delivers_every_robot() {
    // The scene of the liveness report: (0.3, 0), (0.0809, 0.2992), ... to the antipodes.
    ring_swaps_deliver(5, 0.3, 300);
}

#[test]
fn ring_swap_of_ten_delivers_every_robot() {
    ring_swaps_deliver(10, 0.4, 300);
}

#[test]
fn ring_swap_of_twenty_delivers_every_robot() {
    ring_swaps_deliver(20, 0.7, 400);
}

/// Mean speed of the team's projected points over the last `steps` control steps of a
/// scene, as a fraction of the top speed.
fn late_speed_fraction(out: &hcswarm_tests::scenes::SceneOutcome, n: usize, steps: usize) -> f32 {
    let tail = &out.travel_per_step[out.travel_per_step.len() - steps..];
    let top =
        hcswarm_core::Calibration::E_PUCK2.top_speed() * hcswarm_tests::scenes::CONTROL_PERIOD_S;
    tail.iter().sum::<f32>() / (steps * n) as f32 / top
}

#[test]
fn a_packed_crowd_sent_to_one_point_never_brakes_on_the_solver_and_settles() {
    // 40 robots packed closer than the safety distance, all told to drive to the centre at
    // full speed: every tick is solved, escaped or held on purpose (no solver failure
    // braking), nobody touches, and the deadlock rule settles robots that cannot progress
    // instead of having them orbit the unreachable point for ever.
    let safety = SafetyConfig::default();
    let n = 40;
    let centre = |_: usize, _: &[RobotBody]| Point::origin();
    let (mut ticks, mut holds, mut jammed) = (0, 0, 0);
    for seed in 0..2 {
        let starts = adversarial_starts(n, seed, 0.6);
        let out = go_to_goal(&safety, &starts, &centre, 300, true, 0.6);
        let orbiting = go_to_goal(
            &SafetyConfig {
                sidestep_patience_ticks: 0,
                ..SafetyConfig::default()
            },
            &starts,
            &centre,
            300,
            true,
            0.6,
        );
        let settled = late_speed_fraction(&out, n, 50);
        let without = late_speed_fraction(&orbiting, n, 50);
        println!(
            "seed {seed}: {} holds, {} jammed, {} settled robot-ticks, late speed {settled:.3} (without the hysteresis {without:.3})",
            out.holds, out.jammed, out.settled
        );
        assert_eq!(out.contacts, 0, "seed {seed}");
        assert_eq!(out.brakes, 0, "seed {seed}: braked");
        assert!(out.settled > 0, "seed {seed}: nobody settled");
        assert!(
            settled < 0.5 * without,
            "seed {seed}: the team still circles ({settled:.3} of the top speed, {without:.3} without the hysteresis)"
        );
        ticks += 300 * n as u32;
        holds += out.holds;
        jammed += out.jammed;
    }
    println!("{holds} holds and {jammed} jammed of {ticks} robot-ticks");
}
