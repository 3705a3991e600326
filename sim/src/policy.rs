//! Team policies run inside the simulator: the scripted heuristics (a sanity baseline per
//! task), a uniformly random policy, and the episode runner.

use crate::batch::EpisodeInfo;
use crate::env::Env;
use crate::render::Recording;
use hcswarm_core::{Percept, Point, PoseExt, Task, Vec2, observation_size, unit_vector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// What a team policy sees each control step.
pub struct PolicyInput<'a> {
    pub task: Task,
    /// One percept per robot (world-frame; scripted policies read these).
    pub percepts: &'a [Percept],
    /// `[N, obs_dim]` encoded observations (learned policies read these).
    pub observations: &'a [f32],
    /// Top speed in m/s.
    pub top_speed: f32,
    /// Distance of the controlled point ahead of the axle.
    pub projection_distance_m: f32,
}

/// A policy for the whole team; each robot's action is `[ux, uy]` in [-1, 1].
pub trait TeamPolicy {
    /// Called at the start of every episode.
    fn reset(&mut self, n_agents: usize);
    /// Writes one action per robot.
    fn act(&mut self, input: &PolicyInput<'_>, actions: &mut [[f32; 2]]);
}

/// Action that drives the projected point with world velocity `u` (m/s).
fn action_for(percept: &Percept, u: Vec2, top_speed: f32) -> [f32; 2] {
    let body = (percept.pose.inverse_transform_vector(&u) / top_speed).cap_magnitude(1.0);
    [body.x, body.y]
}

/// Projected point of a robot.
fn projected(percept: &Percept, l: f32) -> Point {
    percept.pose.position() + percept.pose.forward() * l
}

/// Pushes away from neighbours closer than `radius`, stronger when closer.
fn separation(percept: &Percept, radius: f32) -> Vec2 {
    percept.neighbours.iter().fold(Vec2::zeros(), |acc, n| {
        let d = percept.pose.position() - n.pose.position();
        let dist = d.norm();
        if dist < radius && dist > 1e-6 {
            acc + d * ((radius - dist) / (radius * dist))
        } else {
            acc
        }
    })
}

/// Spacing of the heuristic's formation slots, a little over the safety filter's.
const SLOT_SPACING_M: f32 = 0.16;

/// Offset of formation slot `i` of a sunflower (Vogel) spiral: slots fill a disc evenly,
/// about [`SLOT_SPACING_M`] apart, slot 0 nearest the centre.
fn slot_offset(i: usize) -> Vec2 {
    const GOLDEN_ANGLE: f32 = 2.399_963;
    let radius = 0.62 * SLOT_SPACING_M * (i as f32 + 0.5).sqrt();
    unit_vector(i as f32 * GOLDEN_ANGLE) * radius
}

/// Scripted per-task controller, decentralised: each robot uses its own percept, its index
/// in the team and its memory.
///
/// - Rendezvous: head for its own formation slot around the midpoint of the visible
///   team's centroid and the arena centre.
/// - Navigation: head for the gap between the obstacles, then for its own formation slot
///   in the target region, pushed off obstacles and neighbours.
/// - Predator-Prey: pursue the prey's predicted position when visible, else its last-seen
///   position, else patrol a circle around the arena centre.
#[derive(Clone, Debug, Default)]
pub struct HeuristicPolicy {
    last_seen: Vec<Option<Point>>,
    step: u32,
}

impl HeuristicPolicy {
    pub fn new() -> Self {
        Self::default()
    }
}

impl TeamPolicy for HeuristicPolicy {
    fn reset(&mut self, n_agents: usize) {
        self.last_seen = vec![None; n_agents];
        self.step = 0;
    }

    fn act(&mut self, input: &PolicyInput<'_>, actions: &mut [[f32; 2]]) {
        if self.last_seen.len() != input.percepts.len() {
            self.reset(input.percepts.len());
        }
        let vmax = input.top_speed;
        let l = input.projection_distance_m;
        let n_agents = input.percepts.len();
        for (i, (p, a)) in input.percepts.iter().zip(actions.iter_mut()).enumerate() {
            let me = projected(p, l);
            let half = (p.nearest_wall_point - p.arena_centre).norm().max(0.5);
            let goal = match input.task {
                Task::Rendezvous => {
                    let sum: Vec2 = p
                        .neighbours
                        .iter()
                        .map(|n| n.pose.translation.vector)
                        .sum::<Vec2>()
                        + p.pose.translation.vector;
                    let local = sum / (p.neighbours.len() + 1) as f32;
                    Point::from((local + p.arena_centre.coords) * 0.5) + slot_offset(i)
                }
                Task::Navigation => {
                    let target = p.target.map_or(p.arena_centre, |t| t.centre);
                    // Three lanes through the gap, so the team does not queue on one point.
                    let lane = (i % 3) as f32 - 1.0;
                    let gap = p.arena_centre + Vec2::new(0.13 * lane * half, 0.15 * half);
                    if me.y < gap.y - 0.02 {
                        gap
                    } else {
                        target + slot_offset(i)
                    }
                }
                Task::PredatorPrey => {
                    if let Some(prey) = p.prey {
                        self.last_seen[i] = Some(prey.position);
                        prey.position + prey.velocity * 0.5
                    } else if let Some(seen) = self.last_seen[i].filter(|s| (*s - me).norm() > 0.05)
                    {
                        seen
                    } else {
                        self.last_seen[i] = None;
                        let phase = std::f32::consts::TAU * i as f32 / n_agents as f32
                            + 0.02 * self.step as f32;
                        p.arena_centre + unit_vector(phase) * (0.5 * half)
                    }
                }
            };
            let mut u = (goal - me) * 2.0;
            u = u.cap_magnitude(vmax);
            let mut push = separation(p, 0.11) * (0.6 * vmax);
            // Keep to the right of neighbours straight ahead: breaks the head-on symmetry
            // in which barrier-filtered robots can stall.
            let heading = (u / u.norm().max(1e-6)).cap_magnitude(1.0);
            for n in &p.neighbours {
                let d = n.pose.position() - p.pose.position();
                let dist = d.norm();
                if dist < 0.25 && d.dot(&heading) > 0.7 * dist {
                    push += Vec2::new(heading.y, -heading.x) * (0.4 * vmax * (0.25 - dist) / 0.25);
                }
            }
            if input.task == Task::Navigation {
                for o in &p.obstacles {
                    let d = me - o.nearest_point;
                    let dist = d.norm();
                    let reach = 0.1;
                    if dist < reach && dist > 1e-6 {
                        push += d * ((reach - dist) / (reach * dist)) * vmax;
                    }
                }
            }
            *a = action_for(p, (u + push).cap_magnitude(vmax), vmax);
        }
        self.step += 1;
    }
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
            };
            env.reset();
            return info;
        }
    }
}
