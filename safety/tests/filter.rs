//! Safety filter behaviour: no intervention when clear, constraint satisfaction and
//! optimality on random scenes (checked against an independent exact 2-D solver), and
//! braking on degenerate input.

use hcswarm_core::{Obstacle, Point, Pose2, PoseExt, Vec2, pose, unit_vector};
use hcswarm_safety::{
    Arena, BrakeReason, ConstraintId, FilterStatus, NeighbourState, SafetyConfig, SafetyFilter,
    SafetyInput,
};
use proptest::prelude::*;

/// The QP's linear constraints `g . u >= -rhs`, derived from the crate docs independently
/// of the filter's code.
fn constraints(c: &SafetyConfig, input: &SafetyInput<'_>) -> Vec<(Vec2, f32)> {
    let l = c.projection_distance_m;
    let proj = |pose: &Pose2| pose.position() + pose.forward() * l;
    let p = proj(&input.pose);
    let gamma = c.barrier_gain;
    let mut out = Vec::new();
    let ds = 2.0 * (c.body_radius_m + l) + c.margin_m;
    for n in input.neighbours {
        let d = p - proj(&n.pose);
        out.push((d * 2.0, 0.5 * gamma * (d.norm_squared() - ds * ds)));
    }
    let dobj = c.body_radius_m + l + 0.5 * c.margin_m;
    for o in input.obstacles {
        let (q, reach) = match *o {
            Obstacle::Circle { centre, radius } => (centre, radius + dobj),
            Obstacle::Box { .. } => (o.nearest_point(p), dobj),
        };
        let d = p - q;
        out.push((d * 2.0, gamma * (d.norm_squared() - reach * reach)));
    }
    if let Some(a) = input.arena {
        out.push((Vec2::new(-1.0, 0.0), gamma * (a.max.x - p.x - dobj)));
        out.push((Vec2::new(1.0, 0.0), gamma * (p.x - a.min.x - dobj)));
        out.push((Vec2::new(0.0, -1.0), gamma * (a.max.y - p.y - dobj)));
        out.push((Vec2::new(0.0, 1.0), gamma * (p.y - a.min.y - dobj)));
    }
    out
}

/// Exact minimiser of `|u - u0|^2` over `g_i . u >= -rhs_i`, `|u| <= s`, by enumerating
/// the candidate optima of a 2-D QP (unconstrained point, one or two active constraints).
fn reference_solution(cons: &[(Vec2, f32)], u0: Vec2, s: f32) -> Option<Vec2> {
    let cons: Vec<(Vec2, f64)> = cons
        .iter()
        .map(|(g, r)| {
            let n = g.norm();
            (*g * (1.0 / n), (*r / n) as f64)
        })
        .collect();
    let feasible = |u: Vec2| {
        u.norm() <= s * (1.0 + 1e-5) && cons.iter().all(|(a, b)| (a.dot(&u) as f64) >= -b - 1e-6)
    };
    let mut candidates = vec![u0, u0.cap_magnitude(s)];
    for (i, (a, b)) in cons.iter().enumerate() {
        // Projection onto the line a . u = -b.
        let t = -*b as f32 - a.dot(&u0);
        candidates.push(u0 + *a * t);
        // The line's intersections with the speed circle.
        let foot = *a * (-*b as f32);
        let rem = s * s - foot.norm_squared();
        if rem >= 0.0 {
            let tangent = Vec2::new(-a.y, a.x) * rem.sqrt();
            candidates.push(foot + tangent);
            candidates.push(foot - tangent);
        }
        for (a2, b2) in &cons[i + 1..] {
            let det = a.perp(a2);
            if det.abs() > 1e-9 {
                let (r1, r2) = (-*b as f32, -*b2 as f32);
                candidates.push(Vec2::new(
                    (r1 * a2.y - r2 * a.y) / det,
                    (a.x * r2 - a2.x * r1) / det,
                ));
            }
        }
    }
    candidates
        .into_iter()
        .filter(|u| feasible(*u))
        .min_by(|x, y| (*x - u0).norm().total_cmp(&(*y - u0).norm()))
}

fn base_input(neighbours: &[NeighbourState], nominal: Vec2) -> SafetyInput<'_> {
    SafetyInput {
        pose: pose(0.0, 0.0, 0.0),
        nominal,
        neighbours,
        obstacles: &[],
        arena: Some(Arena::square(1.0)),
    }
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
fn head_on_neighbour_is_avoided_and_reported() {
    let mut f = SafetyFilter::new(SafetyConfig::default());
    let c = f.config().clone();
    let n = [NeighbourState::cooperative(pose(
        0.22,
        0.0,
        std::f32::consts::PI,
    ))];
    let input = base_input(&n, Vec2::new(c.max_speed, 0.0));
    let out = f.filter(&input);
    assert_eq!(out.status, FilterStatus::Solved);
    assert!(out.intervened);
    assert!(
        out.active.contains(&ConstraintId::Neighbour(0)),
        "{:?}",
        out.active
    );
    assert!(out.velocity.x < c.max_speed);
    for (g, rhs) in constraints(&c, &input) {
        assert!(g.dot(&out.velocity) >= -rhs - 1e-5);
    }
    // The wheels keep the approved direction within the motor limits.
    let wheels = out.wheels(
        &input.pose,
        c.projection_distance_m,
        &hcswarm_core::Calibration::E_PUCK2,
    );
    assert!(wheels.left.abs() <= 1000.0 + 1e-3 && wheels.right.abs() <= 1000.0 + 1e-3);
}

#[test]
fn degenerate_inputs_brake_with_a_reason() {
    let mut f = SafetyFilter::new(SafetyConfig::default());
    let go = Vec2::new(0.1, 0.0);
    // Bodies overlap.
    let overlap = [NeighbourState::cooperative(pose(0.05, 0.0, 0.0))];
    let out = f.filter(&base_input(&overlap, go));
    assert_eq!(
        out.status,
        FilterStatus::Braking(BrakeReason::Overlap(ConstraintId::Neighbour(0)))
    );
    assert_eq!(out.velocity, Vec2::zeros());
    // Zero distance.
    let same = [NeighbourState::cooperative(pose(0.0, 0.0, 0.0))];
    assert!(f.filter(&base_input(&same, go)).is_braking());
    // NaN everywhere it can hide.
    let nan_pose = [NeighbourState::cooperative(pose(f32::NAN, 0.0, 0.0))];
    assert_eq!(
        f.filter(&base_input(&nan_pose, go)).status,
        FilterStatus::Braking(BrakeReason::InvalidInput)
    );
    let out = f.filter(&base_input(&[], Vec2::new(f32::NAN, 0.0)));
    assert_eq!(out.status, FilterStatus::Braking(BrakeReason::InvalidInput));
    let mut own_nan = base_input(&[], go);
    own_nan.pose.rotation = hcswarm_core::UnitComplex::from_cos_sin_unchecked(f32::INFINITY, 0.0);
    assert!(f.filter(&own_nan).is_braking());
    // Inside the safety distance of two neighbours on opposite sides, without touching:
    // both constraints demand moving away from each, which no velocity can do.
    let squeezed = [
        NeighbourState::cooperative(pose(0.11, 0.0, 0.0)),
        NeighbourState::cooperative(pose(-0.09, 0.0, 0.0)),
    ];
    let out = f.filter(&base_input(&squeezed, go));
    assert_eq!(
        out.status,
        FilterStatus::Braking(BrakeReason::Infeasible),
        "{out:?}"
    );
    // Inside an obstacle; against a wall.
    let obstacles = [Obstacle::Circle {
        centre: Point::new(0.0, 0.05),
        radius: 0.1,
    }];
    let mut inside = base_input(&[], go);
    inside.obstacles = &obstacles;
    assert_eq!(
        f.filter(&inside).status,
        FilterStatus::Braking(BrakeReason::Overlap(ConstraintId::Obstacle(0)))
    );
    let mut outside = base_input(&[], go);
    outside.pose = pose(1.2, 0.0, 0.0);
    assert!(f.filter(&outside).is_braking());
}

#[test]
fn recovers_when_inside_the_margin_but_not_touching() {
    let mut f = SafetyFilter::new(SafetyConfig::default());
    // 0.12 m apart: inside the 0.154 m safety distance, bodies clear.
    let n = [NeighbourState::cooperative(pose(0.12, 0.0, 0.0))];
    let out = f.filter(&base_input(&n, Vec2::new(0.1, 0.0)));
    assert_eq!(out.status, FilterStatus::Solved);
    assert!(out.velocity.x < 0.0, "must back away: {:?}", out.velocity);
}

#[test]
fn non_cooperative_neighbour_gets_the_whole_constraint() {
    let c = SafetyConfig::default();
    let mut f = SafetyFilter::new(c.clone());
    let other_pose = pose(0.25, 0.0, std::f32::consts::PI);
    let coop = [NeighbourState::cooperative(other_pose)];
    // Approaching at 0.12 m/s: the constraint on the relative velocity leaves us less room
    // than half of the barrier budget would.
    let other = [NeighbourState {
        pose: other_pose,
        velocity: Some(Vec2::new(-0.12, 0.0)),
        cooperative: false,
    }];
    let nominal = Vec2::new(c.max_speed, 0.0);
    let a = f.filter(&base_input(&coop, nominal)).velocity;
    let b = f.filter(&base_input(&other, nominal)).velocity;
    assert!(
        b.x < a.x,
        "a non-cooperative, approaching neighbour must slow us more: {b:?} vs {a:?}"
    );
}

fn neighbour_strategy() -> impl Strategy<Value = NeighbourState> {
    (0.08f32..0.7, -3.2f32..3.2, -3.2f32..3.2).prop_map(|(r, angle, heading)| {
        let p = unit_vector(angle) * r;
        NeighbourState::cooperative(pose(p.x, p.y, heading))
    })
}

proptest! {
    // A fixed seed keeps CI reproducible; set HCSWARM_PROPTEST_SEED to explore other scenes.
    #![proptest_config(ProptestConfig {
        cases: 1000,
        rng_seed: proptest::test_runner::RngSeed::Fixed(
            std::env::var("HCSWARM_PROPTEST_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(0x5AFE),
        ),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]

    #[test]
    fn output_satisfies_every_constraint_and_matches_the_exact_optimum(
        neighbours in proptest::collection::vec(neighbour_strategy(), 0..7),
        heading in -3.2f32..3.2,
        x in -0.6f32..0.6,
        y in -0.6f32..0.6,
        nominal_angle in -3.2f32..3.2,
        nominal_speed in 0.0f32..0.2,
        with_obstacles in any::<bool>(),
    ) {
        let c = SafetyConfig::default();
        let mut f = SafetyFilter::new(c.clone());
        let shift = Vec2::new(x, y);
        let neighbours: Vec<NeighbourState> = neighbours
            .into_iter()
            .map(|mut n| { n.pose.translation.vector += shift; n })
            .collect();
        let obstacles = if with_obstacles {
            vec![
                Obstacle::Circle { centre: Point::from(shift + Vec2::new(0.3, 0.2)), radius: 0.1 },
                Obstacle::Box { centre: Point::from(shift + Vec2::new(-0.3, 0.0)), half_extents: Vec2::new(0.08, 0.15) },
            ]
        } else {
            vec![]
        };
        let input = SafetyInput {
            pose: pose(x, y, heading),
            nominal: unit_vector(nominal_angle) * nominal_speed,
            neighbours: &neighbours,
            obstacles: &obstacles,
            arena: Some(Arena::square(1.0)),
        };
        let out = f.filter(&input);
        let cons = constraints(&c, &input);
        match &out.status {
            FilterStatus::Braking(reason) => {
                prop_assert_eq!(out.velocity, Vec2::zeros());
                let legit = match reason {
                    BrakeReason::Overlap(_) => true,
                    BrakeReason::Infeasible => reference_solution(&cons, input.nominal, c.max_speed).is_none(),
                    _ => false,
                };
                prop_assert!(legit, "unexpected brake {:?}", reason);
            }
            FilterStatus::Nominal | FilterStatus::Solved => {
                prop_assert!(out.velocity.norm() <= c.max_speed * (1.0 + 1e-5));
                for (g, rhs) in &cons {
                    let slack = g.dot(&out.velocity) + rhs;
                    prop_assert!(slack >= -1e-5 * g.norm(), "constraint violated by {}", slack);
                }
                let exact = reference_solution(&cons, input.nominal, c.max_speed)
                    .expect("the filter found a feasible point, so one exists");
                let gap = (out.velocity - exact).norm();
                // Interior-point accuracy and f32 output: within 0.1 % of the top speed.
                prop_assert!(gap <= 1e-3 * c.max_speed, "filter {:?}, exact {:?}", out.velocity, exact);
            }
        }
    }
}
