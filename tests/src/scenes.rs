//! Closed-loop scenes: robots with the simulator's differential-drive dynamics, each
//! commanded towards a goal at full speed and filtered by its own [`SafetyFilter`], as the
//! runtime on every robot does.

use hcswarm_core::{Calibration, Point, Pose2, PoseExt, Vec2, pose, unit_vector};
use hcswarm_safety::{Arena, NeighbourState, SafetyConfig, SafetyFilter, SafetyInput};
use hcswarm_sim::{RobotBody, World};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Control period of every scene, s.
pub const CONTROL_PERIOD_S: f32 = 0.1;
/// A robot is at its goal when its projected point is this close to it.
pub const GOAL_TOLERANCE_M: f32 = 0.02;
/// Neighbours farther than this are not given to a robot's filter.
pub const SENSING_RADIUS_M: f32 = 1.0;

/// What a scene measured.
#[derive(Clone, Debug, Default)]
pub struct SceneOutcome {
    /// Per robot, the first control step its projected point was at its goal.
    pub arrivals: Vec<Option<u32>>,
    /// Smallest distance between two projected points over the scene, m.
    pub min_projected_distance: f32,
    /// The same at the scene's first step, and at its last.
    pub first_projected_distance: f32,
    pub last_projected_distance: f32,
    /// Robot pairs in contact, summed over control steps.
    pub contacts: u32,
    /// Filter calls that braked.
    pub brakes: u32,
    /// Filter calls that held on a degenerate scene ([`hcswarm_safety::FilterStatus::Holding`]).
    pub holds: u32,
    /// Robot-ticks jammed (inside a safety distance with no escape, or holding).
    pub jammed: u32,
    /// Robot-ticks on which the deadlock rule had settled the robot.
    pub settled: u32,
    /// Per control step, the distance all projected points moved together, m.
    pub travel_per_step: Vec<f32>,
    /// Filter calls that sidestepped.
    pub sidesteps: u32,
    /// Longest run of consecutive ticks on which a robot inside a safety distance got a
    /// command that did not increase every violated barrier although one existed.
    pub longest_missed_escape: u32,
}

impl SceneOutcome {
    /// Control steps until the last robot arrived, when all did.
    pub fn all_arrived(&self) -> Option<u32> {
        self.arrivals
            .iter()
            .try_fold(0, |acc, a| a.map(|s| acc.max(s)))
    }
}

/// `n` robots evenly spaced on a circle of `radius` about the origin, each moved by uniform
/// noise of up to `noise_m` per axis (seeded), facing the centre; and their antipodal goals.
pub fn ring_swap(n: usize, radius: f32, noise_m: f32, seed: u64) -> (Vec<Pose2>, Vec<Point>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut starts = Vec::with_capacity(n);
    let mut goals = Vec::with_capacity(n);
    for k in 0..n {
        let angle = k as f32 * std::f32::consts::TAU / n as f32;
        let mut p = Point::from(unit_vector(angle) * radius);
        if noise_m > 0.0 {
            p += Vec2::new(
                rng.random_range(-noise_m..=noise_m),
                rng.random_range(-noise_m..=noise_m),
            );
        }
        goals.push(Point::from(-p.coords));
        starts.push(pose(p.x, p.y, (-p.y).atan2(-p.x)));
    }
    (starts, goals)
}

/// Where robot `i` heads, given every robot's state.
pub type GoalOf<'a> = &'a dyn Fn(usize, &[RobotBody]) -> Point;

/// Drives robots from `starts` towards their goals (the projected point, at full speed
/// until 3 cm away) for `steps` control steps or until every robot arrived, with or without
/// one filter per robot, in a square arena of half-side `arena_half_extent_m` (walls enter
/// the filter too).
pub fn go_to_goal(
    safety: &SafetyConfig,
    starts: &[Pose2],
    goal_of: GoalOf<'_>,
    steps: u32,
    filtered: bool,
    arena_half_extent_m: f32,
) -> SceneOutcome {
    let calibration = Calibration::E_PUCK2;
    let top_speed = calibration.top_speed();
    let l = safety.projection_distance_m;
    let arena = Arena::square(arena_half_extent_m);
    let mut world = World::new(arena_half_extent_m, calibration);
    world.robots = starts
        .iter()
        .map(|&pose| RobotBody {
            pose,
            ..RobotBody::default()
        })
        .collect();
    let n = starts.len();
    let mut filters: Vec<SafetyFilter> =
        (0..n).map(|_| SafetyFilter::new(safety.clone())).collect();
    let mut out = SceneOutcome {
        arrivals: vec![None; n],
        min_projected_distance: f32::INFINITY,
        ..SceneOutcome::default()
    };
    let mut missed = vec![0u32; n];
    let mut neighbours = Vec::with_capacity(n);
    let mut wheels = Vec::with_capacity(n);
    for step in 0..steps {
        let robots = world.robots.clone();
        let projected: Vec<Point> = robots
            .iter()
            .map(|r| r.position() + r.pose.forward() * l)
            .collect();
        let mut now = f32::INFINITY;
        for i in 0..n {
            for j in i + 1..n {
                now = now.min((projected[i] - projected[j]).norm());
            }
        }
        out.min_projected_distance = out.min_projected_distance.min(now);
        out.last_projected_distance = now;
        if step == 0 {
            out.first_projected_distance = now;
        }
        let goals: Vec<Point> = (0..n).map(|i| goal_of(i, &robots)).collect();
        for (i, arrival) in out.arrivals.iter_mut().enumerate() {
            if arrival.is_none() && (projected[i] - goals[i]).norm() < GOAL_TOLERANCE_M {
                *arrival = Some(step);
            }
        }
        if out.all_arrived().is_some() {
            break;
        }
        wheels.clear();
        for (i, me) in robots.iter().enumerate() {
            let nominal = ((goals[i] - projected[i]) * 4.0).cap_magnitude(top_speed);
            let velocity = if filtered {
                neighbours.clear();
                neighbours.extend(robots.iter().enumerate().filter_map(|(j, other)| {
                    let near = (other.position() - me.position()).norm() <= SENSING_RADIUS_M;
                    (j != i && near).then(|| NeighbourState::cooperative(other.pose))
                }));
                let input = SafetyInput {
                    pose: me.pose,
                    nominal,
                    neighbours: &neighbours,
                    obstacles: &[],
                    arena: Some(arena),
                    pose_age_margin_m: 0.0,
                };
                let filtered = filters[i].filter(&input);
                out.brakes += filtered.is_braking() as u32;
                out.holds += (filtered.status == hcswarm_safety::FilterStatus::Holding) as u32;
                out.jammed += filtered.is_jammed() as u32;
                out.settled += filtered.settled as u32;
                out.sidesteps += filtered.sidestep as u32;
                let cons = crate::reference::barriers(safety, &input);
                let escapes = cons
                    .iter()
                    .filter(|b| b.violated)
                    .all(|b| b.g.dot(&filtered.velocity) > 0.0);
                if !escapes && crate::reference::escape_exists(&cons, safety.max_speed) {
                    missed[i] += 1;
                    out.longest_missed_escape = out.longest_missed_escape.max(missed[i]);
                } else {
                    missed[i] = 0;
                }
                filtered.velocity
            } else {
                nominal
            };
            let body = me.pose.inverse_transform_vector(&velocity) / top_speed;
            wheels.push(calibration.action_to_wheels([body.x, body.y], l));
        }
        out.contacts += world.step(&wheels, CONTROL_PERIOD_S, 4).robot_robot;
        out.travel_per_step.push(
            world
                .robots
                .iter()
                .zip(&projected)
                .map(|(r, p)| (r.position() + r.pose.forward() * l - p).norm())
                .sum(),
        );
    }
    out
}

/// `n` robots scattered over the arena with random headings, centres at least 2.2 body
/// radii apart: some start inside each other's safety distance.
pub fn adversarial_starts(n: usize, seed: u64, half_extent: f32) -> Vec<Pose2> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let min_gap = 2.2 * Calibration::E_PUCK2.body_radius_m;
    let limit = half_extent - 0.1;
    let mut placed: Vec<Pose2> = Vec::with_capacity(n);
    while placed.len() < n {
        let p = Point::new(
            rng.random_range(-limit..limit),
            rng.random_range(-limit..limit),
        );
        if placed.iter().all(|q| (q.position() - p).norm() >= min_gap) {
            placed.push(pose(
                p.x,
                p.y,
                rng.random_range(-std::f32::consts::PI..std::f32::consts::PI),
            ));
        }
    }
    placed
}
