//! Team policies run inside the simulator: the two scripted baselines that measure each
//! task's room for cooperation, a uniformly random policy, and the episode runner.
//!
//! - [`LocalPolicy`] is the best scripted policy we have that sees only what a learned
//!   actor sees: it reads each robot's encoded observation back with
//!   [`decode_observation`] and nothing else (no memory, no communication, no index).
//! - [`OraclePolicy`] sees the whole state and plans for the team: where to meet, which
//!   gap each robot takes, which side of the prey each predator closes from.
//!
//! The gap between the two, measured through the safety filter in docs/results/REPORT.md,
//! "Simulator", is what a cooperative policy can win.

use crate::batch::EpisodeInfo;
use crate::env::Env;
use crate::render::Recording;
use hcswarm_core::{
    ObservationView, Percept, Point, PoseExt, Task, Vec2, decode_observation, observation_size,
    unit_vector,
};
use hcswarm_task::navigation_tile_half_width;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// What a team policy sees each control step.
pub struct PolicyInput<'a> {
    pub task: Task,
    /// One percept per robot (world-frame, from measured poses).
    pub percepts: &'a [Percept],
    /// `[N, obs_dim]` encoded observations (learned and local policies read these).
    pub observations: &'a [f32],
    /// Top speed in m/s.
    pub top_speed: f32,
    /// Distance of the controlled point ahead of the axle.
    pub projection_distance_m: f32,
    /// The environment itself: ground truth, for oracles only.
    pub env: &'a Env,
}

/// A policy for the whole team; each robot's action is `[ux, uy]` in [-1, 1].
pub trait TeamPolicy {
    /// Called at the start of every episode.
    fn reset(&mut self, n_agents: usize);
    /// Writes one action per robot.
    fn act(&mut self, input: &PolicyInput<'_>, actions: &mut [[f32; 2]]);
}

/// Gain of the go-to-point controllers, 1/s.
const GAIN: f32 = 2.0;

/// Inside the Navigation target, robots move at most this fraction of the top speed: slow
/// enough that the safety filter's deadlock rule leaves a settling crowd alone.
const SETTLE_SPEED: f32 = 0.4;

/// Action that moves the projected point with body-frame velocity `u` (m/s).
fn body_action(u: Vec2, top_speed: f32) -> [f32; 2] {
    let a = (u / top_speed).cap_magnitude(1.0);
    [a.x, a.y]
}

/// Pushes away from points closer than `radius`, more when closer; `points` are
/// displacements from the robot.
fn repulsion<'a>(points: impl Iterator<Item = &'a Vec2>, radius: f32) -> Vec2 {
    points.fold(Vec2::zeros(), |acc, d| {
        let dist = d.norm();
        if dist < radius && dist > 1e-6 {
            acc - d * ((radius - dist) / (radius * dist))
        } else {
            acc
        }
    })
}

impl<T: TeamPolicy + ?Sized> TeamPolicy for &mut T {
    fn reset(&mut self, n_agents: usize) {
        (**self).reset(n_agents)
    }
    fn act(&mut self, input: &PolicyInput<'_>, actions: &mut [[f32; 2]]) {
        (**self).act(input, actions)
    }
}

impl<T: TeamPolicy + ?Sized> TeamPolicy for Box<T> {
    fn reset(&mut self, n_agents: usize) {
        (**self).reset(n_agents)
    }
    fn act(&mut self, input: &PolicyInput<'_>, actions: &mut [[f32; 2]]) {
        (**self).act(input, actions)
    }
}

/// The best scripted policy that uses only each robot's own observation.
///
/// - Rendezvous: drive to the centroid of the robot and the neighbours it sees; alone, wait.
/// - Navigation: drive at the target, slide around obstacles on the side of the target,
///   keep off walls and neighbours; inside the region, settle towards its centre.
/// - Predator-Prey: intercept the prey when it is in sight; otherwise sweep straight ahead,
///   turning off walls and spreading away from other predators.
#[derive(Clone, Debug, Default)]
pub struct LocalPolicy {
    view: ObservationView,
    sensing_radius: f32,
}

impl LocalPolicy {
    pub fn new() -> Self {
        Self::default()
    }

    /// Body-frame velocity of robot's projected point for its observation.
    fn velocity(&self, task: Task, vmax: f32) -> Vec2 {
        let v = &self.view;
        let neighbours: Vec<Vec2> = v.neighbours.iter().map(|n| n.position).collect();
        let keep_apart = repulsion(neighbours.iter(), 0.18) * (0.8 * vmax);
        match task {
            Task::Rendezvous => {
                if neighbours.is_empty() {
                    return Vec2::zeros();
                }
                // Towards the neighbours' centroid, pulled harder by those near the edge of
                // sensing range, so no link of the team breaks on the way.
                let r = self.sensing_radius;
                let pull: Vec2 = neighbours
                    .iter()
                    .map(|p| {
                        let x = (p.norm() / r).min(0.95);
                        p / (1.0 - x * x)
                    })
                    .sum();
                // A gentle gain: a robot among close neighbours moves slowly, so one pulled
                // from the edge of range can keep up.
                (pull * (0.5 / (neighbours.len() + 1) as f32)).cap_magnitude(vmax) + keep_apart
            }
            Task::Navigation => {
                let Some(target) = v.target else {
                    return Vec2::zeros();
                };
                let to_target = target.centre;
                if target.inside {
                    // Settle towards the centre, slowly, making room for the others.
                    return (to_target * GAIN).cap_magnitude(SETTLE_SPEED * vmax) + keep_apart;
                }
                let heading = to_target / to_target.norm().max(1e-6);
                let mut u = heading * vmax;
                // An obstacle in the way is followed round, always keeping it on the same
                // hand (a bug algorithm without memory: no local minimum under a wide
                // obstacle); one beside the path only pushes off.
                for o in &v.obstacles {
                    let d = o.norm();
                    if !(1e-6..=0.3).contains(&d) {
                        continue;
                    }
                    let away = -o / d;
                    let blocking = -away.dot(&heading);
                    if d < 0.2 && blocking > 0.5 {
                        let along = Vec2::new(-away.y, away.x);
                        u = (along + away * ((0.2 - d) / 0.2)) * vmax;
                        break;
                    }
                    u += away * ((0.3 - d) / 0.3 * 0.5 * vmax);
                }
                if let Some(wall) = v.wall {
                    let d = wall.norm();
                    if d < 0.15 && d > 1e-6 {
                        u -= wall / d * ((0.15 - d) / 0.15 * vmax);
                    }
                }
                u.cap_magnitude(vmax) + keep_apart
            }
            Task::PredatorPrey => {
                if let Some(prey) = v.prey {
                    // The prey's own velocity: relative one plus ours.
                    let prey_velocity = prey.velocity + Vec2::new(v.forward_speed, 0.0);
                    let lead = (prey.position.norm() / vmax).min(2.0);
                    let aim = prey.position + prey_velocity * lead;
                    return aim / aim.norm().max(1e-6) * vmax;
                }
                let mut u = Vec2::new(vmax, 0.0);
                if let Some(wall) = v.wall {
                    let d = wall.norm();
                    if d < 0.35 && d > 1e-6 {
                        u -= wall / d * (2.0 * vmax * (0.35 - d) / 0.35);
                    }
                }
                let spread = repulsion(neighbours.iter(), 0.6) * vmax;
                (u + spread).cap_magnitude(vmax)
            }
        }
    }
}

impl TeamPolicy for LocalPolicy {
    fn reset(&mut self, _n_agents: usize) {}

    fn act(&mut self, input: &PolicyInput<'_>, actions: &mut [[f32; 2]]) {
        let dim = observation_size(input.task);
        let encoder = input.env.config().encoder();
        self.sensing_radius = encoder.sensing_radius_m;
        let vmax = input.top_speed;
        for (obs, action) in input.observations.chunks_exact(dim).zip(actions.iter_mut()) {
            self.view = decode_observation(input.task, &encoder, obs)
                .expect("observations come from the same layout");
            *action = body_action(self.velocity(input.task, vmax), vmax);
        }
    }
}

/// A scripted team that sees the whole state and plans together.
///
/// - Rendezvous: every robot drives to the team's minimax centre (the point whose farthest
///   robot is nearest), fixed at the start.
/// - Navigation: the team splits over the gaps so that the queues finish together;
///   each robot lines up below its gap, drives through, then settles into the target.
/// - Predator-Prey: the predators spread over evenly spaced directions around the prey and
///   close in together once they surround it.
#[derive(Clone, Debug, Default)]
pub struct OraclePolicy {
    /// Per robot, the meeting point (Rendezvous).
    goals: Vec<Point>,
    /// Per robot, the gap it passes (Navigation) and how far it got.
    gaps: Vec<(usize, GapPhase)>,
    /// Per robot, the side of the prey it takes and how far it is from it, radians
    /// (Predator-Prey, every step).
    sides: Vec<(f32, f32)>,
    /// Whether every predator is near its side of the prey.
    surrounded: bool,
    planned: bool,
}

impl OraclePolicy {
    pub fn new() -> Self {
        Self::default()
    }

    fn plan(&mut self, env: &Env) {
        let robots: Vec<Point> = env.world().robots.iter().map(|r| r.position()).collect();
        let n = robots.len();
        self.goals.clear();
        self.gaps.clear();
        match env.config().task {
            Task::Rendezvous => {
                let a = env.config().arena_half_extent_m;
                let limit =
                    a - env.config().start_wall_clearance_m - team_radius(n, PACKED_SPACING_M);
                let c = minimax_centre(&robots);
                let c = Point::new(c.x.clamp(-limit, limit), c.y.clamp(-limit, limit));
                self.goals = vec![c; n];
            }
            Task::Navigation => {
                let target = env.target().expect("navigation has a target");
                let gaps = env.gaps();
                let vmax = env.config().calibration.top_speed();
                // Seconds between two robots passing the same gap in single file.
                let headway = 1.6 * env.config().start_spacing_m / vmax;
                let mut busy = vec![0.0f32; gaps.len()];
                let mut order: Vec<usize> = (0..n).collect();
                let time_via = |i: usize, g: usize| {
                    ((robots[i] - gaps[g].centre).norm() + (gaps[g].centre - target.centre).norm())
                        / vmax
                };
                let best_time = |i: usize| {
                    (0..gaps.len())
                        .map(|g| time_via(i, g))
                        .fold(f32::MAX, f32::min)
                };
                order.sort_by(|&x, &y| best_time(x).total_cmp(&best_time(y)));
                self.gaps = vec![(0, GapPhase::LineUp); n];
                for i in order {
                    let g = (0..gaps.len())
                        .min_by(|&x, &y| {
                            let tx = time_via(i, x) + busy[x];
                            let ty = time_via(i, y) + busy[y];
                            tx.total_cmp(&ty)
                        })
                        .expect("the layout has gaps");
                    busy[g] += headway;
                    self.gaps[i] = (g, GapPhase::LineUp);
                }
            }
            Task::PredatorPrey => {}
        }
        self.planned = true;
    }

    /// World-frame velocity of robot `i`'s projected point.
    fn velocity(&mut self, env: &Env, i: usize, vmax: f32, l: f32) -> Vec2 {
        let robots = &env.world().robots;
        let me = robots[i].position() + robots[i].pose.forward() * l;
        let towards = |p: Point, gain: f32| ((p - me) * gain).cap_magnitude(vmax);
        match env.config().task {
            Task::Rendezvous => towards(self.goals[i], GAIN),
            Task::Navigation => {
                let gaps = env.gaps();
                let (g, phase) = self.gaps[i];
                let gap = gaps[g];
                let target = env.target().expect("navigation has a target");
                // Line up below the gap, go straight through it, then to the target.
                let reach =
                    0.3 * navigation_tile_half_width(env.config().arena_half_extent_m) + 0.1;
                let approach = gap.centre + Vec2::new(0.0, -reach);
                let exit = gap.centre + Vec2::new(0.0, reach);
                let phase = match phase {
                    GapPhase::LineUp
                        if (me - approach).norm() < 0.05
                            || me.y > approach.y + 0.02 && (me.x - gap.centre.x).abs() < 0.05 =>
                    {
                        GapPhase::Through
                    }
                    GapPhase::Through if me.y > exit.y - 0.05 => GapPhase::Beyond,
                    other => other,
                };
                self.gaps[i].1 = phase;
                match phase {
                    GapPhase::LineUp => towards(approach, 4.0),
                    GapPhase::Through => towards(Point::new(gap.centre.x, exit.y), 4.0),
                    GapPhase::Beyond => {
                        let inside = (me - target.centre).norm() < target.radius;
                        let cap = if inside { SETTLE_SPEED * vmax } else { vmax };
                        ((target.centre - me) * GAIN).cap_magnitude(cap)
                    }
                }
            }
            Task::PredatorPrey => {
                let prey = env.prey().expect("predator-prey has a prey");
                let (slot_angle, error) = self.sides[i];
                let radius = if self.surrounded || error.abs() < 0.3 {
                    0.0
                } else {
                    RING
                };
                let lead = if robots.len() == 1 {
                    ((prey.position - me).norm() / vmax).min(2.0)
                } else {
                    0.5
                };
                let a = env.config().arena_half_extent_m - 0.05;
                let slot = prey.position + unit_vector(slot_angle) * radius + prey.velocity * lead;
                towards(Point::new(slot.x.clamp(-a, a), slot.y.clamp(-a, a)), 10.0)
            }
        }
    }

    /// Predator-Prey: predators in the order of their bearing from the prey take evenly
    /// spaced sides, rotated to fit where they are; a lone predator just pursues.
    fn assign_sides(&mut self, env: &Env) {
        let prey = env.prey().expect("predator-prey has a prey").position;
        let robots = &env.world().robots;
        let n = robots.len();
        let bearings: Vec<f32> = robots
            .iter()
            .map(|r| {
                let d = r.position() - prey;
                d.y.atan2(d.x)
            })
            .collect();
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&x, &y| bearings[x].total_cmp(&bearings[y]));
        let step = std::f32::consts::TAU / n as f32;
        let (s, c) = order
            .iter()
            .enumerate()
            .fold((0.0, 0.0), |(s, c), (k, &j)| {
                let a = bearings[j] - step * k as f32;
                (s + a.sin(), c + a.cos())
            });
        let offset = s.atan2(c);
        self.sides = vec![(0.0, 0.0); n];
        for (rank, &j) in order.iter().enumerate() {
            let slot = offset + step * rank as f32;
            self.sides[j] = (slot, wrapped(bearings[j] - slot));
        }
        self.surrounded = n > 1 && self.sides.iter().all(|(_, e)| e.abs() < 0.6);
        if n == 1 {
            self.sides[0] = (bearings[0], 0.0);
        }
    }
}

/// An angle in (-pi, pi].
fn wrapped(angle: f32) -> f32 {
    let pi = std::f32::consts::PI;
    pi - (pi - angle).rem_euclid(std::f32::consts::TAU)
}

impl TeamPolicy for OraclePolicy {
    fn reset(&mut self, _n_agents: usize) {
        self.planned = false;
    }

    fn act(&mut self, input: &PolicyInput<'_>, actions: &mut [[f32; 2]]) {
        let env = input.env;
        if !self.planned {
            self.plan(env);
        }
        if env.config().task == Task::PredatorPrey {
            self.assign_sides(env);
        }
        let vmax = input.top_speed;
        for (i, action) in actions.iter_mut().enumerate() {
            let u = self.velocity(env, i, vmax, input.projection_distance_m);
            let pose = env.world().robots[i].pose;
            *action = body_action(pose.inverse_transform_vector(&u), vmax);
        }
    }
}

/// Distance from the prey at which the oracle's predators hold their side until the team
/// surrounds it.
const RING: f32 = 0.2;

/// Progress of a Navigation robot through its gap.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum GapPhase {
    /// Driving to the point below the gap.
    LineUp,
    /// Driving straight up through it.
    Through,
    /// Past it, heading for the target.
    Beyond,
}

/// Spacing of a packed team: a little over the 0.154 m the safety filter keeps between
/// projected points, plus room for the robots' headings.
const PACKED_SPACING_M: f32 = 0.2;

/// Radius of the disc that `n` robots `spacing` apart fill.
fn team_radius(n: usize, spacing: f32) -> f32 {
    0.6 * spacing * (n as f32 - 0.5).max(0.5).sqrt()
}

/// The point whose farthest robot is nearest (Badoiu-Clarkson iterations: within 1 % of the
/// minimax distance for these team sizes).
fn minimax_centre(points: &[Point]) -> Point {
    let mut c = points[0];
    for k in 1..200 {
        let far = points
            .iter()
            .max_by(|a, b| (*a - c).norm_squared().total_cmp(&(*b - c).norm_squared()))
            .expect("at least one point");
        c += (far - c) / (k as f32 + 1.0);
    }
    c
}

/// Uniformly random actions, seeded.
pub struct RandomPolicy {
    rng: ChaCha8Rng,
}

impl RandomPolicy {
    pub fn new(seed: u64) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }
}

impl TeamPolicy for RandomPolicy {
    fn reset(&mut self, _n_agents: usize) {}

    fn act(&mut self, _input: &PolicyInput<'_>, actions: &mut [[f32; 2]]) {
        for a in actions {
            *a = [
                self.rng.random_range(-1.0..=1.0),
                self.rng.random_range(-1.0..=1.0),
            ];
        }
    }
}

/// Runs one episode of `env` from its current state to termination or truncation, then
/// resets it. With `recording`, every step's scene is appended to it.
pub fn run_episode(
    env: &mut Env,
    policy: &mut dyn TeamPolicy,
    mut recording: Option<&mut Recording>,
) -> EpisodeInfo {
    let n = env.config().n_agents;
    let task = env.config().task;
    let mut percepts = vec![Percept::default(); n];
    let mut observations = vec![0.0; n * observation_size(task)];
    let mut actions = vec![[0.0f32; 2]; n];
    policy.reset(n);
    if let Some(r) = recording.as_deref_mut() {
        r.push(env);
    }
    loop {
        for (i, p) in percepts.iter_mut().enumerate() {
            env.percept_into(i, p);
        }
        env.observe_into(&mut observations);
        let input = PolicyInput {
            task,
            percepts: &percepts,
            observations: &observations,
            top_speed: env.config().calibration.top_speed(),
            projection_distance_m: env.config().projection_distance_m,
            env,
        };
        policy.act(&input, &mut actions);
        let out = env.step(&actions);
        if let Some(r) = recording.as_deref_mut() {
            r.push(env);
        }
        if out.terminated || out.truncated {
            let info = EpisodeInfo {
                steps: out.episode_step,
                success: out.terminated,
                collisions: env.episode_collisions(),
                episode_return: env.episode_return(),
                distance_per_robot: env.episode_distance_per_robot(),
            };
            env.reset();
            return info;
        }
    }
}
