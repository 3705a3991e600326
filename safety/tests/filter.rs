//! Safety filter behaviour on hand-built scenes: no intervention when clear, the binding
//! constraint reported, escape from inside the safety distance (never a freeze while a
//! separating direction exists), braking only on unusable input, the deadlock rule, and
//! answers that do not depend on anything but the scene.
//!
//! Property tests over random scenes (exact optimum, liveness) live in the end-to-end
//! crate, beside the constraints it derives independently from the docs.

use hcswarm_core::{Obstacle, Point, PoseExt, UnitComplex, Vec2, pose};
use hcswarm_safety::{
    Arena, BrakeReason, ConstraintId, FilterStatus, NeighbourState, SafetyConfig, SafetyFilter,
    SafetyInput, SafetyOutput,
};

fn base_input(neighbours: &[NeighbourState], nominal: Vec2) -> SafetyInput<'_> {
    SafetyInput {
        pose: pose(0.0, 0.0, 0.0),
        nominal,
        neighbours,
        obstacles: &[],
        arena: Some(Arena::square(1.0)),
        pose_age_margin_m: 0.0,
    }
}

fn filter(input: &SafetyInput<'_>) -> SafetyOutput {
    SafetyFilter::new(SafetyConfig::default()).filter(input)
}

/// Projected point of a pose under the default projection distance.
fn projected(p: &hcswarm_core::Pose2) -> Point {
    p.position() + p.forward() * SafetyConfig::default().projection_distance_m
}

#[test]
fn no_intervention_when_nothing_is_near() {
    let mut f = SafetyFilter::new(SafetyConfig::default());
    let far = [NeighbourState::cooperative(pose(0.8, 0.5, 1.0))];
    for nominal in [Vec2::new(0.1, 0.05), Vec2::new(-0.12, 0.0), Vec2::zeros()] {
        let out = f.filter(&base_input(&far, nominal));
        assert_eq!(out.velocity, nominal);
        assert!(!out.intervened);
        assert_eq!(out.status, FilterStatus::Nominal);
    }
}

#[test]
fn a_too_fast_nominal_is_scaled_not_filtered() {
    let c = SafetyConfig::default();
    // The action box's corner: sqrt(2) times the top speed, nothing near.
    let corner = Vec2::new(c.max_speed, c.max_speed);
    let out = filter(&base_input(&[], corner));
    assert_eq!(out.status, FilterStatus::Nominal);
    assert!(!out.intervened);
    assert!((out.velocity.norm() - c.max_speed).abs() < 1e-6);
    assert!((out.velocity.normalize() - corner.normalize()).norm() < 1e-6);
}

#[test]
fn head_on_neighbour_is_avoided_and_reported() {
    let c = SafetyConfig::default();
    let n = [NeighbourState::cooperative(pose(
        0.26,
        0.0,
        std::f32::consts::PI,
    ))];
    let input = base_input(&n, Vec2::new(c.max_speed, 0.0));
    let out = filter(&input);
    assert_eq!(out.status, FilterStatus::Solved);
    assert!(!out.sidestep, "slowed, not stalled: {out:?}");
    assert!(out.intervened);
    assert!(
        out.active.contains(&ConstraintId::Neighbour(0)),
        "{:?}",
        out.active
    );
    assert!(out.velocity.x < c.max_speed);
    // The wheels keep the approved direction within the motor limits.
    let wheels = out.wheels(
        &input.pose,
        c.projection_distance_m,
        &hcswarm_core::Calibration::E_PUCK2,
    );
    assert!(wheels.left.abs() <= 1000.0 + 1e-3 && wheels.right.abs() <= 1000.0 + 1e-3);
}

#[test]
fn only_unusable_input_brakes() {
    let go = Vec2::new(0.1, 0.0);
    // NaN everywhere it can hide.
    let nan_pose = [NeighbourState::cooperative(pose(f32::NAN, 0.0, 0.0))];
    assert_eq!(
        filter(&base_input(&nan_pose, go)).status,
        FilterStatus::Braking(BrakeReason::InvalidInput)
    );
    let out = filter(&base_input(&[], Vec2::new(f32::NAN, 0.0)));
    assert_eq!(out.status, FilterStatus::Braking(BrakeReason::InvalidInput));
    assert_eq!(out.velocity, Vec2::zeros());
    let mut own_nan = base_input(&[], go);
    own_nan.pose.rotation = UnitComplex::from_cos_sin_unchecked(f32::INFINITY, 0.0);
    assert!(filter(&own_nan).is_braking());
    // Standing exactly on a neighbour: no direction separates them.
    let same = [NeighbourState::cooperative(pose(0.0, 0.0, 0.0))];
    assert_eq!(
        filter(&base_input(&same, go)).status,
        FilterStatus::Braking(BrakeReason::Overlap(ConstraintId::Neighbour(0)))
    );
    // On the centre of a circular obstacle.
    let obstacles = [Obstacle::Circle {
        centre: Point::new(0.03, 0.0),
        radius: 0.1,
    }];
    let mut on_centre = base_input(&[], go);
    on_centre.obstacles = &obstacles;
    assert_eq!(
        filter(&on_centre).status,
        FilterStatus::Braking(BrakeReason::Overlap(ConstraintId::Obstacle(0)))
    );
}

/// Asserts that `out` moves the robot and opens the gap to `other`'s projected point.
fn separates(out: &SafetyOutput, me: &hcswarm_core::Pose2, other: &hcswarm_core::Pose2) {
    assert_eq!(out.status, FilterStatus::Solved, "{out:?}");
    assert!(out.violated > 0 && out.escape_level > 0.5, "{out:?}");
    let d = projected(me) - projected(other);
    assert!(d.dot(&out.velocity) > 0.0, "must back away: {out:?}");
    assert!(out.velocity.norm() <= SafetyConfig::default().max_speed * (1.0 + 1e-5));
}

#[test]
fn escapes_from_deep_inside_the_safety_distance() {
    let me = pose(0.0, 0.0, 0.0);
    // 0.05 to 0.12 m between centres, facing each other or not: the old filter demanded an
    // escape faster than the top speed here and froze.
    for (x, heading) in [
        (0.12, 0.0),
        (0.09, std::f32::consts::PI),
        (0.08, 1.0),
        (0.075, 2.5),
    ] {
        let other = pose(x, 0.0, heading);
        let n = [NeighbourState::cooperative(other)];
        // Whatever the policy wants, even straight into the neighbour.
        for nominal in [Vec2::new(0.12, 0.0), Vec2::zeros(), Vec2::new(0.0, -0.1)] {
            separates(&filter(&base_input(&n, nominal)), &me, &other);
        }
    }
}

#[test]
fn exact_contact_and_overlap_still_allow_separating_motion() {
    let r = SafetyConfig::default().body_radius_m;
    let me = pose(0.0, 0.0, 0.0);
    // The simulator resolves contacts to exactly two radii; a sensing error can report less,
    // down to projected points that have crossed.
    for (gap, heading) in [
        (2.0 * r, std::f32::consts::PI),
        (2.0 * r - 0.005, 0.0),
        (0.03, 3.0),
    ] {
        let other = pose(gap, 0.0, heading);
        let n = [NeighbourState::cooperative(other)];
        let out = filter(&base_input(&n, Vec2::new(0.1, 0.0)));
        assert!(out.violated > 0 && out.escape_level > 0.5, "{out:?}");
        // The axle centre moves along the heading with the forward part of u.
        let centre_velocity = me.forward() * me.forward().dot(&out.velocity);
        let away = me.position() - other.position();
        assert!(
            away.dot(&centre_velocity) > 0.0,
            "bodies must part: {out:?}"
        );
    }
}

#[test]
fn escapes_walls_and_obstacles_it_is_pressed_against() {
    let c = SafetyConfig::default();
    // Against the east wall, facing it.
    let mut wall = base_input(&[], Vec2::new(0.1, 0.0));
    wall.pose = pose(1.0 - c.body_radius_m, 0.3, 0.0);
    let out = filter(&wall);
    assert!(out.violated > 0 && out.velocity.x < 0.0, "{out:?}");
    // Outside the arena altogether: back in.
    wall.pose = pose(1.2, 0.0, 0.0);
    assert!(filter(&wall).velocity.x < 0.0);
    // Inside a box and touching a circle.
    let obstacles = [
        Obstacle::Box {
            centre: Point::new(0.0, 0.08),
            half_extents: Vec2::new(0.3, 0.1),
        },
        Obstacle::Circle {
            centre: Point::new(0.0, -0.2),
            radius: 0.15,
        },
    ];
    let mut inside = base_input(&[], Vec2::new(0.1, 0.0));
    inside.obstacles = &obstacles[..1];
    let out = filter(&inside);
    assert!(
        out.violated > 0 && out.velocity.y < 0.0,
        "out through the near face: {out:?}"
    );
    inside.obstacles = &obstacles[1..];
    inside.pose = pose(0.0, -0.2 + 0.15 + 0.037, 0.0);
    let out = filter(&inside);
    assert!(out.velocity.y > 0.0, "away from the circle: {out:?}");
}

#[test]
fn squeezed_between_two_neighbours_it_holds_still_rather_than_brake() {
    // Both barriers demand moving away from each, which no velocity can do: the filter keeps
    // the gap to both (no worse than standing still) instead of a braking error.
    let squeezed = [
        NeighbourState::cooperative(pose(0.11, 0.0, 0.0)),
        NeighbourState::cooperative(pose(-0.09, 0.0, 0.0)),
    ];
    let out = filter(&base_input(&squeezed, Vec2::new(0.1, 0.0)));
    assert_eq!(out.status, FilterStatus::Solved, "{out:?}");
    assert!(out.velocity.x.abs() < 1e-4, "{out:?}");
}

#[test]
fn non_cooperative_neighbour_gets_the_whole_constraint() {
    let c = SafetyConfig::default();
    let other_pose = pose(0.25, 0.0, std::f32::consts::PI);
    let coop = [NeighbourState::cooperative(other_pose)];
    // Approaching at 0.12 m/s: the constraint on the relative velocity leaves us less room
    // than half of the barrier budget would.
    let other = [NeighbourState::non_cooperative(
        other_pose,
        Some(Vec2::new(-0.12, 0.0)),
    )];
    let nominal = Vec2::new(c.max_speed, 0.0);
    let a = filter(&base_input(&coop, nominal)).velocity;
    let b = filter(&base_input(&other, nominal)).velocity;
    assert!(
        b.x < a.x,
        "a non-cooperative, approaching neighbour must slow us more: {b:?} vs {a:?}"
    );
}

#[test]
fn head_on_stand_off_sidesteps_to_the_right() {
    let c = SafetyConfig::default();
    // Two robots nose to nose at the safety distance, each driving at the other: without the
    // rule both stop for good.
    let me = pose(0.0, 0.0, 0.0);
    let other = pose(c.pair_safety_distance() + 0.06, 0.0, std::f32::consts::PI);
    let n = [NeighbourState::cooperative(other)];
    let out = filter(&base_input(&n, Vec2::new(c.max_speed, 0.0)));
    assert!(out.sidestep, "{out:?}");
    assert!(out.velocity.y < -0.5 * c.max_speed, "to the right: {out:?}");
    // The other robot, mirrored, goes to its right too: they pass each other.
    let mine = [NeighbourState::cooperative(me)];
    let mut mirrored = base_input(&mine, Vec2::new(-c.max_speed, 0.0));
    mirrored.pose = other;
    let theirs = filter(&mirrored);
    assert!(
        theirs.sidestep && theirs.velocity.y > 0.5 * c.max_speed,
        "{theirs:?}"
    );
    // Turned off, the stand-off stays.
    let off = SafetyConfig {
        stall_fraction: 0.0,
        ..SafetyConfig::default()
    };
    let stuck = SafetyFilter::new(off).filter(&base_input(&n, Vec2::new(c.max_speed, 0.0)));
    assert!(
        !stuck.sidestep && stuck.velocity.norm() < 0.1 * c.max_speed,
        "{stuck:?}"
    );
}

#[test]
fn the_same_scene_always_gets_the_same_answer() {
    // No wall-clock limit: only the scene decides. Interleave other scenes (and solver sizes)
    // between repeats; the answer must not move by a bit.
    let c = SafetyConfig::default();
    let crowd: Vec<NeighbourState> = (0..8)
        .map(|k| {
            let a = k as f32 * 0.8;
            NeighbourState::cooperative(pose(0.18 * a.cos(), 0.18 * a.sin(), a + 1.0))
        })
        .collect();
    let scene = base_input(&crowd, Vec2::new(c.max_speed, 0.02));
    let mut f = SafetyFilter::new(c.clone());
    let first = f.filter(&scene);
    assert_eq!(first.status, FilterStatus::Solved);
    for k in 0..200 {
        let other = base_input(&crowd[..k % 8], Vec2::new(0.1, -0.05));
        f.filter(&other);
        let again = f.filter(&scene);
        assert_eq!(again.velocity, first.velocity);
        assert_eq!(again.iterations, first.iterations);
        assert_eq!(again.active, first.active);
    }
}

#[test]
fn invalid_configs_are_refused_with_the_field() {
    let mut c = SafetyConfig::default();
    assert!(c.validate().is_ok());
    c.max_escape_fraction = 1.5;
    let refused = c.validate().unwrap_err();
    assert_eq!(
        (refused.field, refused.rule),
        ("max_escape_fraction", "within [0, 1]")
    );
    assert!(
        refused
            .to_string()
            .contains("max_escape_fraction must be within [0, 1], got 1.5")
    );
    c = SafetyConfig {
        barrier_gain: f32::NAN,
        ..SafetyConfig::default()
    };
    assert_eq!(c.validate().unwrap_err().field, "barrier_gain");
}

#[test]
fn old_poses_widen_the_distance_kept() {
    // A neighbour whose projected point is 0.2 m away (0.046 m beyond the pair distance),
    // facing away: clear with fresh poses; with 0.06 m of pose-age margin it is inside the
    // widened distance, and the filter backs this robot out even with no nominal motion.
    let c = SafetyConfig::default();
    let q = pose(0.2, 0.0, 0.0);
    assert!((projected(&q) - projected(&pose(0.0, 0.0, 0.0))).norm() - 0.2 < 1e-6);
    let fresh = [NeighbourState::cooperative(q)];
    let old = [NeighbourState::cooperative(q).with_extra_distance(0.06)];
    let still = filter(&base_input(&fresh, Vec2::zeros()));
    assert_eq!(still.status, FilterStatus::Nominal);
    let widened = filter(&base_input(&old, Vec2::zeros()));
    assert_eq!(widened.status, FilterStatus::Solved);
    assert_eq!(widened.violated, 1);
    assert!(widened.velocity.x < -1e-3, "{widened:?}");

    // Own pose age widens every wall distance: 0.1 m from the east wall is clear fresh, and
    // too close with 0.05 m of margin.
    let near_wall = SafetyInput {
        pose: pose(0.9 - c.projection_distance_m, 0.0, 0.0),
        ..base_input(&[], Vec2::zeros())
    };
    assert_eq!(filter(&near_wall).status, FilterStatus::Nominal);
    let aged = filter(&SafetyInput {
        pose_age_margin_m: 0.05,
        ..near_wall
    });
    assert!(aged.velocity.x < -1e-3, "{aged:?}");
}

#[test]
fn unusable_margins_and_non_unit_rotations_brake() {
    let stretched_at = |x: f32| {
        let mut p = pose(x, 0.0, 0.0);
        p.rotation = UnitComplex::from_cos_sin_unchecked(1.1, 0.0);
        p
    };
    let stretched = stretched_at(0.0);
    let bad_neighbours = [
        [NeighbourState::cooperative(pose(0.5, 0.0, 0.0)).with_extra_distance(f32::NAN)],
        [NeighbourState::cooperative(pose(0.5, 0.0, 0.0)).with_extra_distance(-0.01)],
        [NeighbourState::cooperative(stretched_at(0.5))],
    ];
    for n in &bad_neighbours {
        let out = filter(&base_input(n, Vec2::new(0.1, 0.0)));
        assert_eq!(out.status, FilterStatus::Braking(BrakeReason::InvalidInput));
    }
    let own = SafetyInput {
        pose: stretched,
        ..base_input(&[], Vec2::new(0.1, 0.0))
    };
    assert_eq!(
        filter(&own).status,
        FilterStatus::Braking(BrakeReason::InvalidInput)
    );
    let margin = SafetyInput {
        pose_age_margin_m: f32::INFINITY,
        ..base_input(&[], Vec2::new(0.1, 0.0))
    };
    assert_eq!(
        filter(&margin).status,
        FilterStatus::Braking(BrakeReason::InvalidInput)
    );
}

#[test]
fn a_robot_under_a_long_obstacle_slides_round_it_instead_of_settling() {
    // A goal straight behind a box 2.4 m long: the deadlock rule slides the robot along the
    // box to its end, far more ticks than the settling window, and round it.
    let c = SafetyConfig::default();
    let obstacles = [Obstacle::Box {
        centre: Point::new(0.0, 0.3),
        half_extents: Vec2::new(1.2, 0.15),
    }];
    let up = std::f32::consts::FRAC_PI_2;
    let mut here = Point::new(0.0, 0.0);
    let mut f = SafetyFilter::new(c.clone());
    let (mut settled, mut sidesteps) = (0, 0);
    let mut ticks_to_pass = None;
    for tick in 0..400 {
        let input = SafetyInput {
            pose: pose(here.x, here.y, up),
            nominal: Vec2::new(0.0, c.max_speed),
            neighbours: &[],
            obstacles: &obstacles,
            arena: Some(Arena::square(3.0)),
            pose_age_margin_m: 0.0,
        };
        let out = f.filter(&input);
        settled += out.settled as u32;
        sidesteps += out.sidestep as u32;
        // The projected point moves as commanded; the heading is held for the test.
        here += out.velocity * 0.1;
        if here.y > 0.3 + 0.15 + c.body_radius_m {
            ticks_to_pass = Some(tick);
            break;
        }
    }
    assert_eq!(settled, 0, "settled under an obstacle");
    assert!(
        sidesteps > c.sidestep_patience_ticks,
        "{sidesteps} sidesteps"
    );
    assert!(
        ticks_to_pass.is_some(),
        "still under the box at {here:?} after 400 ticks"
    );
}
