//! One environment: a [`World`] plus the task's state, rewards and completion rule.
//!
//! # Tasks (defaults in [`TaskConfig::new`])
//!
//! - **Rendezvous**: robots start anywhere in the arena (at least 0.15 m apart). Complete
//!   when every robot is within [`TaskConfig::gather_radius_m`] of the team centroid.
//! - **Navigation**: robots start in a band along the bottom wall (`y` in [-0.95, -0.55] m
//!   of a 1 m half-extent, scaled with the arena); a circle (centre (-0.45, 0), radius 0.2)
//!   and a box (centre (0.45, 0), half-extents 0.2 x 0.12) stand between them and the
//!   target region (centre (0, 0.65), radius [`TaskConfig::target_radius_m`]). Complete
//!   when every robot is inside the target region.
//! - **Predator-Prey**: robots are predators; the prey starts at least 0.5 m from every
//!   predator and heads for random waypoints at [`TaskConfig::prey_speed_fraction`] of
//!   the top speed, turning away from predators closer than
//!   [`TaskConfig::prey_flee_radius_m`]. Complete when a predator is within
//!   [`TaskConfig::capture_distance_m`] of the prey.
//!
//! # Rewards (shared by the team, per control step; constants in [`crate::rewards`])
//!
//! ```text
//! r = PROGRESS * (D_prev - D) / A - STEP_COST
//!     - ROBOT_COLLISION * robot_pairs_in_contact - OBSTACLE_COLLISION * obstacle_contacts
//!     + COMPLETION * completed
//! ```
//!
//! `A` is the arena half-extent and the potential `D` is: the mean distance to the team
//! centroid (Rendezvous), the mean distance outside the target region (Navigation), the
//! smallest predator-prey distance (Predator-Prey). Completion terminates the episode;
//! reaching the episode limit truncates it (not terminal, for value bootstrapping).

use crate::config::{TaskConfig, rewards};
use crate::world::{Contacts, RobotBody, World};
use hcswarm_core::{
    GlobalRobot, NeighbourPercept, Obstacle, ObstaclePercept, Percept, Point, Pose2, TargetPercept,
    Task, TrackPercept, Twist, Vec2, WheelSpeeds, encode_global_state, encode_observation,
    global_state_size, observation_size, pose,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::f32::consts::PI;

/// The prey of Predator-Prey.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Prey {
    pub position: Point,
    pub velocity: Vec2,
    pub waypoint: Point,
}

/// What one control step produced.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StepOutcome {
    /// Shared team reward.
    pub reward: f32,
    /// The task was completed this step (terminal).
    pub terminated: bool,
    /// The episode limit was reached without completion (not terminal).
    pub truncated: bool,
    /// Contacts during the step.
    pub contacts: Contacts,
    /// Control steps taken in the episode so far, this one included.
    pub episode_step: u32,
}

/// A single environment of one task.
#[derive(Clone, Debug)]
pub struct Env {
    config: TaskConfig,
    world: World,
    prey: Option<Prey>,
    target: Option<TargetPercept>,
    rng: ChaCha8Rng,
    step: u32,
    potential: f32,
    wheels: Vec<WheelSpeeds>,
    percept: Percept,
    globals: Vec<GlobalRobot>,
    /// World velocity of every robot, refreshed by `observe_into`.
    velocities: Vec<Vec2>,
    /// Collisions (robot pairs + robot-obstacle contacts) in the current episode.
    episode_collisions: u32,
    episode_return: f32,
}

impl Env {
    /// A new environment, already reset; the same `seed` gives the same episodes bit for bit.
    pub fn new(config: TaskConfig, seed: u64) -> Result<Self, crate::SimError> {
        config.validate()?;
        let mut world = World::new(config.arena_half_extent_m, config.calibration);
        world.robots = vec![RobotBody::default(); config.n_agents];
        if config.task == Task::Navigation {
            let a = config.arena_half_extent_m;
            world.obstacles = vec![
                Obstacle::Circle {
                    centre: Point::new(-0.45 * a, 0.0),
                    radius: 0.2 * a,
                },
                Obstacle::Box {
                    centre: Point::new(0.45 * a, 0.0),
                    half_extents: Vec2::new(0.2 * a, 0.12 * a),
                },
            ];
        }
        let n = config.n_agents;
        let mut env = Self {
            config,
            world,
            prey: None,
            target: None,
            rng: ChaCha8Rng::seed_from_u64(seed),
            step: 0,
            potential: 0.0,
            wheels: vec![WheelSpeeds::STOP; n],
            percept: Percept::default(),
            globals: vec![GlobalRobot::default(); n],
            velocities: vec![Vec2::zeros(); n],
            episode_collisions: 0,
            episode_return: 0.0,
        };
        env.reset();
        Ok(env)
    }

    pub fn config(&self) -> &TaskConfig {
        &self.config
    }

    pub fn world(&self) -> &World {
        &self.world
    }

    pub fn prey(&self) -> Option<&Prey> {
        self.prey.as_ref()
    }

    pub fn target(&self) -> Option<TargetPercept> {
        self.target
    }

    /// Control steps taken in the current episode.
    pub fn episode_step(&self) -> u32 {
        self.step
    }

    /// Collisions counted in the current episode.
    pub fn episode_collisions(&self) -> u32 {
        self.episode_collisions
    }

    /// Sum of rewards in the current episode.
    pub fn episode_return(&self) -> f32 {
        self.episode_return
    }

    /// Starts a new episode with fresh random starts drawn from this environment's stream.
    pub fn reset(&mut self) {
        let a = self.config.arena_half_extent_m;
        let n = self.config.n_agents;
        let (lo, hi) = match self.config.task {
            Task::Navigation => (
                Point::new(-0.8 * a, -0.95 * a),
                Point::new(0.8 * a, -0.55 * a),
            ),
            _ => (Point::new(-0.9 * a, -0.9 * a), Point::new(0.9 * a, 0.9 * a)),
        };
        let min_sep = 0.15_f32.min(0.9 * ((hi.x - lo.x) * (hi.y - lo.y) / n as f32).sqrt());
        let mut placed: Vec<Point> = Vec::with_capacity(n);
        for i in 0..n {
            let mut p = Point::origin();
            for attempt in 0..1000 {
                p = Point::new(
                    self.rng.random_range(lo.x..hi.x),
                    self.rng.random_range(lo.y..hi.y),
                );
                let sep = if attempt < 500 {
                    min_sep
                } else {
                    2.2 * self.config.calibration.body_radius_m
                };
                if placed.iter().all(|q| (*q - p).norm() >= sep) {
                    break;
                }
            }
            placed.push(p);
            let heading = self.rng.random_range(-PI..PI);
            self.world.robots[i] = RobotBody {
                pose: pose(p.x, p.y, heading),
                twist: Twist::default(),
            };
        }
        self.prey = None;
        self.target = None;
        match self.config.task {
            Task::PredatorPrey => {
                let mut p = Point::origin();
                for _ in 0..1000 {
                    p = self.random_point(0.85 * a);
                    if placed.iter().all(|q| (*q - p).norm() >= 0.5 * a) {
                        break;
                    }
                }
                let waypoint = self.random_point(0.85 * a);
                self.prey = Some(Prey {
                    position: p,
                    velocity: Vec2::zeros(),
                    waypoint,
                });
            }
            Task::Navigation => {
                self.target = Some(TargetPercept {
                    centre: Point::new(0.0, 0.65 * a),
                    radius: self.config.target_radius_m(),
                });
            }
            Task::Rendezvous => {}
        }
        self.step = 0;
        self.episode_collisions = 0;
        self.episode_return = 0.0;
        self.potential = self.compute_potential();
    }

    fn random_point(&mut self, half: f32) -> Point {
        Point::new(
            self.rng.random_range(-half..half),
            self.rng.random_range(-half..half),
        )
    }

    /// Advances one control step. `actions` holds one `[ux, uy]` per robot: the desired
    /// body-frame velocity of the projected point, in [-1, 1] of the top speed.
    /// Does not reset: call [`Env::reset`] after a terminated or truncated step.
    pub fn step(&mut self, actions: &[[f32; 2]]) -> StepOutcome {
        assert_eq!(actions.len(), self.config.n_agents, "one action per robot");
        let c = &self.config;
        for (w, a) in self.wheels.iter_mut().zip(actions) {
            *w = c.calibration.action_to_wheels(*a, c.projection_distance_m);
        }
        if c.actuation_noise > 0.0 {
            let sigma = c.actuation_noise;
            for w in &mut self.wheels {
                let nl: f32 = StandardNormal.sample(&mut self.rng);
                let nr: f32 = StandardNormal.sample(&mut self.rng);
                w.left *= 1.0 + sigma * nl;
                w.right *= 1.0 + sigma * nr;
                *w = c.calibration.saturate(*w);
            }
        }
        let dt = c.control_period_s;
        let contacts = self.world.step(&self.wheels, dt, c.substeps);
        if self.prey.is_some() {
            self.step_prey(dt);
        }
        self.step += 1;
        let completed = self.completed();
        let potential = self.compute_potential();
        let c = &self.config;
        let collisions = contacts.robot_robot + contacts.robot_obstacle;
        let mut reward = rewards::PROGRESS * (self.potential - potential) / c.arena_half_extent_m
            - rewards::STEP_COST
            - rewards::ROBOT_COLLISION * contacts.robot_robot as f32
            - rewards::OBSTACLE_COLLISION * contacts.robot_obstacle as f32;
        if completed {
            reward += rewards::COMPLETION;
        }
        self.potential = potential;
        self.episode_collisions += collisions;
        self.episode_return += reward;
        StepOutcome {
            reward,
            terminated: completed,
            truncated: !completed && self.step >= c.episode_limit,
            contacts,
            episode_step: self.step,
        }
    }

    fn step_prey(&mut self, dt: f32) {
        let c = &self.config;
        let a = c.arena_half_extent_m;
        let speed = c.prey_speed_fraction * c.calibration.top_speed();
        let flee_r2 = c.prey_flee_radius_m * c.prey_flee_radius_m;
        let body_radius = c.calibration.body_radius_m;
        let margin = 0.08 * a;
        let mut prey = self.prey.expect("called for Predator-Prey");
        if (prey.waypoint - prey.position).norm() < 0.05 * a {
            prey.waypoint = self.random_point(0.85 * a);
        }
        let mut dir = prey.waypoint - prey.position;
        dir /= dir.norm().max(1e-6);
        let mut flee = Vec2::zeros();
        for r in &self.world.robots {
            let d = prey.position - r.position();
            let d2 = d.norm_squared();
            if d2 < flee_r2 && d2 > 1e-12 {
                flee += d * (1.0 / d2);
            }
        }
        if flee != Vec2::zeros() {
            // Flee, but slide along walls instead of pressing into them.
            let limit = a - margin;
            if prey.position.x > limit && flee.x > 0.0 || prey.position.x < -limit && flee.x < 0.0 {
                flee.x = 0.0;
            }
            if prey.position.y > limit && flee.y > 0.0 || prey.position.y < -limit && flee.y < 0.0 {
                flee.y = 0.0;
            }
            let n = flee.norm();
            if n > 1e-9 {
                dir = flee * (1.0 / n);
            }
        }
        prey.velocity = dir * speed;
        let limit = a - body_radius;
        let next = prey.position + prey.velocity * dt;
        prey.position = Point::new(next.x.clamp(-limit, limit), next.y.clamp(-limit, limit));
        self.prey = Some(prey);
    }

    fn compute_potential(&self) -> f32 {
        let robots = &self.world.robots;
        match self.config.task {
            Task::Rendezvous => {
                let c = self.centroid();
                robots
                    .iter()
                    .map(|r| (r.position() - c).norm())
                    .sum::<f32>()
                    / robots.len() as f32
            }
            Task::Navigation => {
                let t = self.target.expect("navigation has a target");
                robots
                    .iter()
                    .map(|r| ((r.position() - t.centre).norm() - t.radius).max(0.0))
                    .sum::<f32>()
                    / robots.len() as f32
            }
            Task::PredatorPrey => self.prey_distance(),
        }
    }

    fn centroid(&self) -> Point {
        let sum: Vec2 = self
            .world
            .robots
            .iter()
            .map(|r| r.pose.translation.vector)
            .sum();
        Point::from(sum / self.world.robots.len() as f32)
    }

    fn prey_distance(&self) -> f32 {
        let prey = self.prey.expect("predator-prey has a prey");
        self.world
            .robots
            .iter()
            .map(|r| (r.position() - prey.position).norm())
            .fold(f32::INFINITY, f32::min)
    }

    /// Whether the task's completion condition holds now.
    pub fn completed(&self) -> bool {
        match self.config.task {
            Task::Rendezvous => {
                let c = self.centroid();
                let r = self.config.gather_radius_m();
                self.world
                    .robots
                    .iter()
                    .all(|b| (b.position() - c).norm() <= r)
            }
            Task::Navigation => {
                let t = self.target.expect("navigation has a target");
                self.world
                    .robots
                    .iter()
                    .all(|b| (b.position() - t.centre).norm() <= t.radius)
            }
            Task::PredatorPrey => self.prey_distance() <= self.config.capture_distance_m(),
        }
    }

    /// Fills `out` with robot `agent`'s percept, reusing its allocations.
    pub fn percept_into(&self, agent: usize, out: &mut Percept) {
        self.percept_with_velocities(agent, out, |j| self.world.robots[j].velocity());
    }

    fn percept_with_velocities(
        &self,
        agent: usize,
        out: &mut Percept,
        velocity: impl Fn(usize) -> Vec2,
    ) {
        out.clear();
        let me = &self.world.robots[agent];
        out.pose = me.pose;
        out.twist = me.twist;
        let r2 = self.config.sensing_radius_m * self.config.sensing_radius_m;
        for (j, other) in self.world.robots.iter().enumerate() {
            if j != agent && (other.position() - me.position()).norm_squared() <= r2 {
                out.neighbours.push(NeighbourPercept {
                    pose: other.pose,
                    velocity: velocity(j),
                });
            }
        }
        out.arena_centre = Point::origin();
        out.nearest_wall_point = self.world.nearest_wall_point(me.position());
        if let Some(prey) = self.prey
            && (prey.position - me.position()).norm_squared() <= r2
        {
            out.prey = Some(TrackPercept {
                position: prey.position,
                velocity: prey.velocity,
            });
        }
        out.target = self.target;
        for o in &self.world.obstacles {
            out.obstacles.push(ObstaclePercept {
                nearest_point: o.nearest_point(me.position()),
            });
        }
    }

    /// A new percept of robot `agent`.
    pub fn percept(&self, agent: usize) -> Percept {
        let mut p = Percept::default();
        self.percept_into(agent, &mut p);
        p
    }

    /// Writes every robot's observation into `out` (`n_agents * observation_size`).
    pub fn observe_into(&mut self, out: &mut [f32]) {
        let task = self.config.task;
        let dim = observation_size(task);
        assert_eq!(
            out.len(),
            dim * self.config.n_agents,
            "observation buffer size"
        );
        let encoder = self.config.encoder();
        let mut percept = std::mem::take(&mut self.percept);
        let mut velocities = std::mem::take(&mut self.velocities);
        for (v, r) in velocities.iter_mut().zip(&self.world.robots) {
            *v = r.velocity();
        }
        for (agent, chunk) in out.chunks_exact_mut(dim).enumerate() {
            self.percept_with_velocities(agent, &mut percept, |j| velocities[j]);
            encode_observation(task, &encoder, &percept, chunk)
                .expect("chunk sized from the layout");
        }
        self.percept = percept;
        self.velocities = velocities;
    }

    /// Size of one global state for this environment.
    pub fn global_state_size(&self) -> usize {
        global_state_size(self.config.task, self.config.n_agents)
    }

    /// Writes the centralised critic's global state into `out`.
    pub fn global_state_into(&mut self, out: &mut [f32]) {
        for (g, r) in self.globals.iter_mut().zip(&self.world.robots) {
            *g = GlobalRobot {
                pose: r.pose,
                twist: r.twist,
            };
        }
        let prey = self.prey.map(|p| TrackPercept {
            position: p.position,
            velocity: p.velocity,
        });
        let time = self.step as f32 / self.config.episode_limit as f32;
        encode_global_state(
            self.config.task,
            &self.config.encoder(),
            Point::origin(),
            &self.globals,
            prey,
            time,
            out,
        )
        .expect("buffer sized from the layout");
    }

    /// Places robots by hand (for tests and scripted scenes); the potential restarts.
    pub fn set_robots(&mut self, poses: &[Pose2]) {
        assert_eq!(poses.len(), self.config.n_agents);
        for (r, &pose) in self.world.robots.iter_mut().zip(poses) {
            *r = RobotBody {
                pose,
                twist: Twist::default(),
            };
        }
        self.potential = self.compute_potential();
    }

    /// Places the prey by hand (Predator-Prey only).
    pub fn set_prey(&mut self, position: Point) {
        if let Some(p) = &mut self.prey {
            p.position = position;
            self.potential = self.compute_potential();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hcswarm_core::centroid;

    fn env(task: Task, n: usize) -> Env {
        Env::new(TaskConfig::new(task, n), 7).unwrap()
    }

    #[test]
    fn rendezvous_completion_on_hand_built_scenes() {
        let mut e = env(Task::Rendezvous, 3);
        e.set_robots(&[
            pose(0.0, 0.0, 0.0),
            pose(0.1, 0.0, 0.0),
            pose(0.05, 0.1, 0.0),
        ]);
        assert!(e.completed());
        e.set_robots(&[
            pose(0.0, 0.0, 0.0),
            pose(0.1, 0.0, 0.0),
            pose(0.6, 0.1, 0.0),
        ]);
        assert!(!e.completed());
        let out = e.step(&[[0.0, 0.0]; 3]);
        assert!(!out.terminated && !out.truncated);
    }

    #[test]
    fn navigation_completes_only_with_everyone_inside() {
        let mut e = env(Task::Navigation, 3);
        let t = e.target().unwrap();
        let inside = |dx: f32| pose(t.centre.x + dx, t.centre.y, 0.0);
        e.set_robots(&[inside(-0.1), inside(0.0), inside(0.1)]);
        assert!(e.completed());
        let out = e.step(&[[0.0, 0.0]; 3]);
        assert!(out.terminated);
        assert!(out.reward > rewards::COMPLETION - 0.1);
        e.set_robots(&[inside(-0.1), inside(0.0), pose(0.0, -0.8, 0.0)]);
        assert!(!e.completed());
    }

    #[test]
    fn predator_prey_capture() {
        let mut e = env(Task::PredatorPrey, 3);
        e.set_robots(&[
            pose(0.0, 0.0, 0.0),
            pose(-0.8, 0.8, 0.0),
            pose(0.8, -0.8, 0.0),
        ]);
        e.set_prey(Point::new(0.07, 0.0));
        assert!(e.completed());
        e.set_prey(Point::new(0.5, 0.0));
        assert!(!e.completed());
    }

    #[test]
    fn collisions_are_counted_and_penalised() {
        let mut e = env(Task::Rendezvous, 3);
        let mean_to_centroid = |e: &Env| {
            let r = &e.world().robots;
            let c = centroid(&r.iter().map(|b| b.position()).collect::<Vec<_>>()).unwrap();
            r.iter().map(|b| (b.position() - c).norm()).sum::<f32>() / 3.0
        };
        // Two robots facing each other 8 cm apart (centres) touch within one step; the
        // third stands far away.
        e.set_robots(&[
            pose(-0.03, 0.5, 0.0),
            pose(0.05, 0.5, PI),
            pose(0.8, -0.8, 0.0),
        ]);
        let before = mean_to_centroid(&e);
        let out = e.step(&[[1.0, 0.0], [1.0, 0.0], [0.0, 0.0]]);
        assert_eq!(out.contacts.robot_robot, 1);
        assert_eq!(e.episode_collisions(), 1);
        // Reward = progress on the mean distance to the centroid - step cost - one collision.
        let expected = rewards::PROGRESS * (before - mean_to_centroid(&e))
            - rewards::STEP_COST
            - rewards::ROBOT_COLLISION;
        assert!(
            (out.reward - expected).abs() < 1e-4,
            "{} vs {expected}",
            out.reward
        );
        let mut apart = env(Task::Rendezvous, 2);
        apart.set_robots(&[pose(-0.5, 0.5, PI), pose(0.5, 0.5, 0.0)]);
        let calm = apart.step(&[[1.0, 0.0], [1.0, 0.0]]);
        assert_eq!(calm.contacts.robot_robot, 0);
    }

    #[test]
    fn obstacle_contacts_are_counted() {
        let mut e = env(Task::Navigation, 1);
        // Just below the circle obstacle, heading up into it.
        e.set_robots(&[pose(-0.45, -0.25, PI / 2.0)]);
        let mut hits = 0;
        for _ in 0..10 {
            hits += e.step(&[[1.0, 0.0]]).contacts.robot_obstacle;
        }
        assert!(hits > 0);
    }

    #[test]
    fn truncates_at_the_episode_limit() {
        let mut c = TaskConfig::new(Task::Rendezvous, 3);
        c.episode_limit = 5;
        let mut e = Env::new(c, 1).unwrap();
        let mut last = StepOutcome::default();
        for _ in 0..5 {
            last = e.step(&[[0.0, 0.0]; 3]);
        }
        assert!(last.truncated && !last.terminated && last.episode_step == 5);
    }

    #[test]
    fn invalid_configs_are_refused() {
        let mut c = TaskConfig::new(Task::Rendezvous, 0);
        assert!(
            Env::new(c.clone(), 0)
                .unwrap_err()
                .to_string()
                .contains("n_agents")
        );
        c.n_agents = 3;
        c.control_period_s = f32::NAN;
        assert!(
            Env::new(c, 0)
                .unwrap_err()
                .to_string()
                .contains("control_period_s")
        );
    }
}
