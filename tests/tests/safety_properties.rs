//! Properties of the safety filter on random scenes, checked against the constraints
//! derived independently from docs/safety.md (`hcswarm_tests::reference`):
//! - while every barrier holds, the output is the exact optimum of the QP;
//! - inside a safety distance, whenever some admissible velocity increases every violated
//!   barrier, the output does so too (the filter never freezes a robot that can move away).

use hcswarm_core::{Obstacle, Point, Vec2, pose, unit_vector};
use hcswarm_safety::{
    Arena, FilterStatus, NeighbourState, SafetyConfig, SafetyFilter, SafetyInput,
};
use hcswarm_tests::reference::{admissible, barriers, escape_exists, exact_qp};
use proptest::prelude::*;

fn neighbour_strategy(min_distance: f32) -> impl Strategy<Value = NeighbourState> {
    (min_distance..0.7f32, -3.2f32..3.2, -3.2f32..3.2).prop_map(|(r, angle, heading)| {
        let p = unit_vector(angle) * r;
        NeighbourState::cooperative(pose(p.x, p.y, heading))
    })
}

fn config() -> ProptestConfig {
    // A fixed seed keeps CI reproducible; set HCSWARM_PROPTEST_SEED to explore other scenes.
    ProptestConfig {
        cases: 1000,
        rng_seed: proptest::test_runner::RngSeed::Fixed(
            std::env::var("HCSWARM_PROPTEST_SEED")
                .ok()
                .and_then(|s| s.parse().ok())
                .unwrap_or(0x5AFE),
        ),
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

fn obstacles_near(shift: Vec2, with: bool) -> Vec<Obstacle> {
    if !with {
        return Vec::new();
    }
    vec![
        Obstacle::Circle {
            centre: Point::from(shift + Vec2::new(0.3, 0.2)),
            radius: 0.1,
        },
        Obstacle::Box {
            centre: Point::from(shift + Vec2::new(-0.3, 0.0)),
            half_extents: Vec2::new(0.08, 0.15),
        },
    ]
}

/// A random scene: the robot at `(x, y)`, neighbours placed around it (their offsets scaled
/// by `spread`), optionally two obstacles nearby, in a 2 m arena.
struct Scene {
    me: hcswarm_core::Pose2,
    nominal: Vec2,
    neighbours: Vec<NeighbourState>,
    obstacles: Vec<Obstacle>,
}

impl Scene {
    #[allow(clippy::too_many_arguments)]
    fn new(
        neighbours: Vec<NeighbourState>,
        spread: f32,
        heading: f32,
        x: f32,
        y: f32,
        nominal_angle: f32,
        nominal_speed: f32,
        with_obstacles: bool,
    ) -> Self {
        let shift = Vec2::new(x, y);
        let neighbours = neighbours
            .into_iter()
            .map(|mut n| {
                n.pose.translation.vector = shift + n.pose.translation.vector * spread;
                n
            })
            .collect();
        Self {
            me: pose(x, y, heading),
            nominal: unit_vector(nominal_angle) * nominal_speed,
            neighbours,
            obstacles: obstacles_near(shift, with_obstacles),
        }
    }

    fn input(&self) -> SafetyInput<'_> {
        SafetyInput {
            pose: self.me,
            nominal: self.nominal,
            neighbours: &self.neighbours,
            obstacles: &self.obstacles,
            arena: Some(Arena::square(1.0)),
            pose_age_margin_m: 0.0,
        }
    }
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn output_is_the_exact_optimum_while_every_barrier_holds(
        neighbours in proptest::collection::vec(neighbour_strategy(0.08), 0..7),
        heading in -3.2f32..3.2,
        x in -0.6f32..0.6,
        y in -0.6f32..0.6,
        nominal_angle in -3.2f32..3.2,
        nominal_speed in 0.0f32..0.2,
        with_obstacles in any::<bool>(),
    ) {
        let c = SafetyConfig::default();
        let scene = Scene::new(neighbours, 1.0, heading, x, y, nominal_angle, nominal_speed, with_obstacles);
        let input = scene.input();
        let cons = barriers(&c, &input);
        prop_assume!(cons.iter().all(|b| !b.violated));
        let mut f = SafetyFilter::new(c.clone());
        let out = f.filter(&input);
        prop_assert!(!out.is_braking(), "braked with every barrier holding: {:?}", out);
        prop_assert!(admissible(&cons, out.velocity, c.max_speed, 1e-5));
        if !out.sidestep {
            let nominal = input.nominal.cap_magnitude(c.max_speed);
            let exact = exact_qp(&cons, nominal, c.max_speed)
                .expect("u = 0 is feasible while every barrier holds");
            // Interior-point accuracy and f32 output: within 0.1 % of the top speed.
            prop_assert!((out.velocity - exact).norm() <= 1e-3 * c.max_speed,
                "filter {:?}, exact {:?}", out.velocity, exact);
        }
        if out.status == FilterStatus::Nominal {
            prop_assert!(!out.intervened);
        }
    }

    #[test]
    fn inside_a_safety_distance_it_escapes_whenever_it_can(
        neighbours in proptest::collection::vec(neighbour_strategy(0.06), 1..6),
        heading in -3.2f32..3.2,
        x in -0.95f32..0.95,
        y in -0.95f32..0.95,
        nominal_angle in -3.2f32..3.2,
        nominal_speed in 0.0f32..0.2,
        with_obstacles in any::<bool>(),
    ) {
        let c = SafetyConfig::default();
        // Neighbours between 2.4 and 28 cm: most scenes start inside the pair distance, some
        // bodies overlap; robots near the walls start inside the wall distance.
        let scene = Scene::new(neighbours, 0.4, heading, x, y, nominal_angle, nominal_speed, with_obstacles);
        let input = scene.input();
        let cons = barriers(&c, &input);
        prop_assume!(cons.iter().any(|b| b.violated));
        let out = SafetyFilter::new(c.clone()).filter(&input);
        if escape_exists(&cons, c.max_speed) {
            prop_assert!(!out.is_braking(), "braked though an escape exists: {:?}", out);
            for b in cons.iter().filter(|b| b.violated) {
                prop_assert!(b.g.dot(&out.velocity) > 0.0,
                    "a violated barrier does not increase: {:?}", out);
            }
            prop_assert!(admissible(&cons, out.velocity, c.max_speed, 1e-5));
        }
    }
}
