//! One environment: a [`World`] plus the task's state, rewards and completion rule.
//!
//! docs/tasks.md gives every choice below with its reason; [`TaskConfig::new`] the defaults.
//!
//! # Tasks
//!
//! - **Rendezvous**: the team starts as a connected chain spread over a random part of the
//!   arena (each robot within sensing range of the one placed before it, none closer than
//!   the filter's spacing), so no robot sees the whole team and the arena centre is no
//!   meeting point. Complete when every robot is within [`TaskConfig::gather_radius_m`]
//!   of the team centroid.
//! - **Navigation**: the team starts clustered in a random stretch of a band along the
//!   bottom wall; a circle and a box leave three single-file gaps (at the walls and between
//!   them) on the way to a target region at a random place along the top. Complete when
//!   every robot is inside the target region.
//! - **Predator-Prey**: robots are predators; the prey starts away from them, wanders
//!   between random waypoints, and flees predators within [`TaskConfig::prey_flee_radius_m`]
//!   at [`TaskConfig::prey_speed_fraction`] of the top speed, holonomically and away from
//!   walls and corners, so one predator alone rarely catches it. Complete when a predator
//!   is within [`TaskConfig::capture_distance_m`] of the prey.
//!
//! # Rewards (shared by the team, per control step; constants in [`crate::rewards`])
//!
//! ```text
//! r = k * Phi(s') - Phi(s) - STEP_COST
//!     - ROBOT_COLLISION * robot_pairs_in_contact - OBSTACLE_COLLISION * obstacle_contacts
//!     + COMPLETION * completed
//! Phi(s) = -PROGRESS * D(s) / A,   Phi(terminal) = 0
//! ```
//!
//! `k` is [`TaskConfig::progress_discount`] (1 by default; a trainer's gamma makes the term
//! exactly potential-based shaping for that gamma), `A` the arena
//! half-extent and `D`: the mean distance to the team centroid (Rendezvous), the mean length
//! of the way into the target region, through the best gap from below the obstacles
//! (Navigation), the mean predator-prey distance (Predator-Prey). Completion terminates the episode; the episode limit truncates it (not
//! terminal, for value bootstrapping).
//!
//! # Observations
//!
//! Robots observe measured poses: the true ones, or with [`TaskConfig::observation_noise_m`]
//! and [`TaskConfig::pose_latency_steps`] noisy and late ones. Velocities are finite
//! differences of consecutive measured poses ([`hcswarm_core::finite_difference`]).

use crate::grid::{GRID_MIN_ROBOTS, Grid};
mod prey;
mod rules;
mod starts;

use crate::rewards;
use crate::world::{Contacts, RobotBody, World};
use hcswarm_core::{
    GlobalRobot, NeighbourPercept, ObstaclePercept, Percept, Point, Pose2, PoseExt, TargetPercept,
    Task, TrackPercept, Twist, UnitComplex, Vec2, WheelSpeeds, encode_global_state,
    encode_observation, finite_difference, global_state_size, observation_size, pose, unit_vector,
};
use hcswarm_task::{Gap, TaskConfig, navigation_gaps, navigation_obstacles};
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

/// What robots measure at one control step: poses of every robot and the prey's position.
#[derive(Clone, Debug, Default, PartialEq)]
struct Measurement {
    robots: Vec<Pose2>,
    prey: Option<Point>,
}

/// A single environment of one task.
#[derive(Clone, Debug)]
pub struct Env {
    config: TaskConfig,
    world: World,
    prey: Option<Prey>,
    target: Option<TargetPercept>,
    /// Navigation's gaps, west to east (empty for other tasks).
    gaps: Vec<Gap>,
    /// Draws the starts of each episode, and the seed of its `dynamics_rng`.
    starts_rng: ChaCha8Rng,
    /// Draws within an episode (noise, prey waypoints): whatever the policy does, the next
    /// episode starts the same.
    rng: ChaCha8Rng,
    step: u32,
    potential: f32,
    wheels: Vec<WheelSpeeds>,
    percept: Percept,
    globals: Vec<GlobalRobot>,
    /// Measurements of the last `pose_latency_steps + 2` steps, a ring indexed by step.
    measurements: Vec<Measurement>,
    /// Large teams: the observed robot positions by cell of one sensing radius.
    sensing_grid: Grid,
    /// Collisions (robot pairs + robot-obstacle contacts) in the current episode.
    episode_collisions: u32,
    episode_return: f32,
    /// Path length of every robot's axle centre in the current episode, summed (m).
    episode_distance: f64,
    /// Predator-Prey training curriculum: the share of episodes whose prey starts in sight
    /// of a predator (0 outside a curriculum: the task's own starts).
    prey_in_sight_share: f32,
}

impl Env {
    /// A new environment, already reset; the same `seed` gives the same episodes bit for bit.
    pub fn new(config: TaskConfig, seed: u64) -> Result<Self, crate::SimError> {
        config.validate()?;
        let mut world = World::new(config.arena_half_extent_m, config.calibration);
        world.robots = vec![RobotBody::default(); config.n_agents];
        let mut gaps = Vec::new();
        if config.task == Task::Navigation {
            world.obstacles = navigation_obstacles(config.arena_half_extent_m);
            gaps = navigation_gaps(config.arena_half_extent_m);
        }
        let n = config.n_agents;
        let history = config.pose_latency_steps as usize + 2;
        let mut env = Self {
            world,
            prey: None,
            target: None,
            gaps,
            starts_rng: ChaCha8Rng::seed_from_u64(seed),
            rng: ChaCha8Rng::seed_from_u64(0),
            step: 0,
            potential: 0.0,
            wheels: vec![WheelSpeeds::STOP; n],
            percept: Percept::default(),
            globals: vec![GlobalRobot::default(); n],
            measurements: vec![Measurement::default(); history],
            sensing_grid: Grid::default(),
            episode_collisions: 0,
            episode_return: 0.0,
            episode_distance: 0.0,
            prey_in_sight_share: 0.0,
            config,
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

    /// The gaps of the Navigation layout, west to east (empty for other tasks).
    pub fn gaps(&self) -> &[Gap] {
        &self.gaps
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

    /// Metres each robot's axle centre travelled in the current episode, averaged over the
    /// team (the distance a real robot's odometry would report).
    pub fn episode_distance_per_robot(&self) -> f32 {
        (self.episode_distance / self.world.robots.len().max(1) as f64) as f32
    }

    /// Starts a new episode with fresh random starts drawn from this environment's stream.
    pub fn reset(&mut self) {
        // Starts and in-episode draws come from separate streams, so episode k starts the
        // same for every policy.
        std::mem::swap(&mut self.rng, &mut self.starts_rng);
        self.draw_episode();
        let episode_seed = self.rng.random();
        std::mem::swap(&mut self.rng, &mut self.starts_rng);
        self.rng = ChaCha8Rng::seed_from_u64(episode_seed);
        self.step = 0;
        self.episode_collisions = 0;
        self.episode_return = 0.0;
        self.episode_distance = 0.0;
        self.potential = self.compute_potential();
        // The robots stand still before the first step: every slot holds the start.
        self.measure();
        let first = self.measurements[0].clone();
        for m in &mut self.measurements[1..] {
            m.clone_from(&first);
        }
        self.index_sensing();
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
        self.advance()
    }

    /// Advances one control step with wheel speeds (steps/s, one per robot), as a robot's
    /// runtime sends them; they are saturated to the robots' limit first.
    pub fn step_wheels(&mut self, wheels: &[WheelSpeeds]) -> StepOutcome {
        assert_eq!(
            wheels.len(),
            self.config.n_agents,
            "one wheel command per robot"
        );
        let calibration = self.config.calibration;
        for (w, command) in self.wheels.iter_mut().zip(wheels) {
            *w = calibration.saturate(*command);
        }
        self.advance()
    }

    /// One control step with the wheel speeds in `self.wheels`.
    fn advance(&mut self) -> StepOutcome {
        let c = &self.config;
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
        self.episode_distance += self
            .world
            .robots
            .iter()
            .map(|r| f64::from(r.twist.v.abs() * dt))
            .sum::<f64>();
        if self.prey.is_some() {
            self.step_prey(dt);
        }
        self.step += 1;
        self.measure();
        let completed = self.completed();
        let potential = self.compute_potential();
        let c = &self.config;
        // Potential-based shaping, Phi = -PROGRESS * D / A, with Phi(terminal) = 0.
        let phi = |d: f32| -rewards::PROGRESS * d / c.arena_half_extent_m;
        let next_phi = if completed { 0.0 } else { phi(potential) };
        let collisions = contacts.robot_robot + contacts.robot_obstacle;
        let mut reward = c.progress_discount * next_phi
            - phi(self.potential)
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

    /// Records what robots measure at the current step: true poses, or noisy ones.
    fn measure(&mut self) {
        let slot = self.step as usize % self.measurements.len();
        let mut m = std::mem::take(&mut self.measurements[slot]);
        m.robots.clear();
        m.robots.extend(self.world.robots.iter().map(|r| r.pose));
        m.prey = self.prey.map(|p| p.position);
        let (sigma, sigma_heading) = (
            self.config.observation_noise_m,
            self.config.observation_heading_noise_rad,
        );
        if sigma > 0.0 || sigma_heading > 0.0 {
            let mut noise = || -> f32 { StandardNormal.sample(&mut self.rng) };
            for p in &mut m.robots {
                p.translation.vector += Vec2::new(noise(), noise()) * sigma;
                p.rotation *= UnitComplex::new(noise() * sigma_heading);
            }
            if let Some(prey) = &mut m.prey {
                *prey += Vec2::new(noise(), noise()) * sigma;
            }
        }
        self.measurements[slot] = m;
        self.index_sensing();
    }

    /// A large team's observed positions into the sensing grid, for [`Env::percept_into`].
    fn index_sensing(&mut self) {
        if self.config.n_agents <= GRID_MIN_ROBOTS {
            return;
        }
        let mut grid = std::mem::take(&mut self.sensing_grid);
        let (now, _) = self.observed();
        grid.build(
            now.robots.iter().map(|p| p.position()),
            self.config.arena_half_extent_m,
            self.config.sensing_radius_m,
        );
        self.sensing_grid = grid;
    }

    /// The measurements robots act on now, and the one before it.
    fn observed(&self) -> (&Measurement, &Measurement) {
        let len = self.measurements.len();
        let latest = self.step as usize + len - self.config.pose_latency_steps as usize;
        (
            &self.measurements[latest % len],
            &self.measurements[(latest - 1) % len],
        )
    }

    /// Fills `out` with robot `agent`'s percept from the measured poses, reusing its
    /// allocations.
    pub fn percept_into(&self, agent: usize, out: &mut Percept) {
        let (now, before) = self.observed();
        let dt = self.config.control_period_s;
        out.clear();
        let me = now.robots[agent];
        let here = me.position();
        out.pose = me;
        let motion = finite_difference(&before.robots[agent], &me, dt);
        out.twist = motion.twist;
        out.velocity = motion.velocity;
        let r2 = self.config.sensing_radius_m * self.config.sensing_radius_m;
        let sense = |j: usize| {
            let (other, previous) = (&now.robots[j], &before.robots[j]);
            if j != agent && (other.position() - here).norm_squared() <= r2 {
                out.neighbours.push(NeighbourPercept {
                    pose: *other,
                    // The velocity part of a finite difference, without the turn's atan2.
                    velocity: (other.translation.vector - previous.translation.vector) / dt,
                });
            }
        };
        if self.config.n_agents > GRID_MIN_ROBOTS {
            // The grid's candidates in index order: the same neighbours, in the same order,
            // as the all-pairs pass.
            let mut candidates = Vec::with_capacity(32);
            self.sensing_grid.candidates(here, &mut candidates);
            candidates.sort_unstable();
            candidates.into_iter().for_each(sense);
        } else {
            (0..now.robots.len()).for_each(sense);
        }
        out.nearest_wall_point = self.world.nearest_wall_point(here);
        if let (Some(prey), Some(previous)) = (now.prey, before.prey)
            && (prey - here).norm_squared() <= r2
        {
            out.prey = Some(TrackPercept {
                position: prey,
                velocity: (prey - previous) / dt,
            });
        }
        out.target = self.target;
        for o in &self.world.obstacles {
            out.obstacles.push(ObstaclePercept {
                nearest_point: o.nearest_point(here),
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
        for (agent, chunk) in out.chunks_exact_mut(dim).enumerate() {
            self.percept_into(agent, &mut percept);
            encode_observation(task, &encoder, &percept, chunk)
                .expect("chunk sized from the layout");
        }
        self.percept = percept;
    }

    /// Size of one global state for this environment.
    pub fn global_state_size(&self) -> usize {
        global_state_size(self.config.task, self.config.n_agents)
    }

    /// Writes the centralised critic's global state (true poses and twists) into `out`.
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
            &self.globals,
            prey,
            self.target,
            time,
            out,
        )
        .expect("buffer sized from the layout");
    }

    /// Places robots by hand (for tests and scripted scenes); they stand still and the
    /// potential restarts.
    pub fn set_robots(&mut self, poses: &[Pose2]) {
        assert_eq!(poses.len(), self.config.n_agents);
        for (r, &pose) in self.world.robots.iter_mut().zip(poses) {
            *r = RobotBody {
                pose,
                twist: Twist::default(),
            };
        }
        self.restart_measurements();
    }

    /// Places the prey by hand (Predator-Prey only).
    pub fn set_prey(&mut self, position: Point) {
        if let Some(p) = &mut self.prey {
            p.position = position;
            self.restart_measurements();
        }
    }

    /// Moves the Navigation target by hand.
    pub fn set_target(&mut self, centre: Point) {
        if let Some(t) = &mut self.target {
            t.centre = centre;
            self.potential = self.compute_potential();
        }
    }

    fn restart_measurements(&mut self) {
        self.potential = self.compute_potential();
        for slot in 0..self.measurements.len() {
            let m = &mut self.measurements[slot];
            m.robots.clear();
            m.robots.extend(self.world.robots.iter().map(|r| r.pose));
            m.prey = self.prey.map(|p| p.position);
        }
        self.index_sensing();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hcswarm_core::{Obstacle, centroid};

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
        e.set_robots(&[inside(-0.1), inside(0.0), pose(0.0, -1.2, 0.0)]);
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
    fn a_fleeing_prey_runs_at_the_speed_it_is_set_to() {
        let mut e = env(Task::PredatorPrey, 3);
        let top = e.config().calibration.top_speed();
        let flee_speed = |e: &mut Env| {
            // One predator 0.3 m from the prey in the middle of the arena: it flees.
            e.set_robots(&[
                pose(0.0, 0.0, 0.0),
                pose(-1.2, 1.2, 0.0),
                pose(1.2, -1.2, 0.0),
            ]);
            e.set_prey(Point::new(0.3, 0.0));
            e.step(&[[0.0, 0.0]; 3]);
            e.prey().unwrap().velocity.norm() / top
        };
        let own = e.config().prey_speed_fraction;
        assert!((flee_speed(&mut e) - own).abs() < 1e-4);
        e.set_prey_speed_fraction(0.5).unwrap();
        assert!((flee_speed(&mut e) - 0.5).abs() < 1e-4);
        assert!(e.set_prey_speed_fraction(0.0).is_err());
        assert!(e.set_prey_speed_fraction(f32::NAN).is_err());
        assert_eq!(
            e.config().prey_speed_fraction,
            0.5,
            "a refused speed changes nothing"
        );
    }

    #[test]
    fn in_sight_prey_starts_are_drawn_only_when_asked() {
        let nearest = |e: &Env| {
            let prey = e.prey().unwrap().position;
            e.world()
                .robots
                .iter()
                .map(|r| (r.position() - prey).norm())
                .fold(f32::INFINITY, f32::min)
        };
        let mut task = env(Task::PredatorPrey, 3);
        let mut zero = env(Task::PredatorPrey, 3);
        zero.set_prey_in_sight_share(0.0).unwrap();
        let mut easy = env(Task::PredatorPrey, 3);
        easy.set_prey_in_sight_share(1.0).unwrap();
        let sensing = task.config().sensing_radius_m;
        for _ in 0..20 {
            task.reset();
            zero.reset();
            easy.reset();
            assert!(nearest(&task) >= task.config().prey_start_distance_m);
            assert_eq!(zero.prey().unwrap().position, task.prey().unwrap().position);
            let d = nearest(&easy);
            assert!(
                (0.25..=0.9 * sensing).contains(&d),
                "in-sight start at {d} m"
            );
        }
        assert!(easy.set_prey_in_sight_share(1.5).is_err());
    }

    #[test]
    fn the_distance_travelled_is_each_robots_path_averaged_over_the_team() {
        let mut e = env(Task::Rendezvous, 3);
        e.set_robots(&[
            pose(-0.8, -0.8, 0.0),
            pose(0.8, 0.8, PI),
            pose(0.8, -0.8, 0.0),
        ]);
        let start = e.world().robots[0].position();
        for _ in 0..10 {
            e.step(&[[1.0, 0.0], [0.0, 0.0], [0.0, 0.0]]);
        }
        // Only robot 0 moves, straight ahead: its path is its displacement.
        let moved = (e.world().robots[0].position() - start).norm();
        assert!(moved > 0.05, "{moved}");
        let d = e.episode_distance_per_robot();
        assert!(
            (d - moved / 3.0).abs() < 1e-4,
            "{d} against {}",
            moved / 3.0
        );
        e.reset();
        assert_eq!(e.episode_distance_per_robot(), 0.0);
    }

    #[test]
    fn reward_is_potential_based_shaping_plus_costs() {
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
        let a = e.config().arena_half_extent_m;
        let gamma = e.config().progress_discount;
        let before = mean_to_centroid(&e);
        let out = e.step(&[[1.0, 0.0], [1.0, 0.0], [0.0, 0.0]]);
        assert_eq!(out.contacts.robot_robot, 1);
        assert_eq!(e.episode_collisions(), 1);
        // gamma Phi(s') - Phi(s) - step cost - one collision, with Phi = -PROGRESS D / A.
        let phi = |d: f32| -rewards::PROGRESS * d / a;
        let expected = gamma * phi(mean_to_centroid(&e))
            - phi(before)
            - rewards::STEP_COST
            - rewards::ROBOT_COLLISION;
        assert!(
            (out.reward - expected).abs() < 1e-4,
            "{} vs {expected}",
            out.reward
        );
        // On completion the next potential is 0: the whole remaining distance is paid out.
        let mut done = env(Task::Rendezvous, 2);
        done.set_robots(&[pose(-0.05, 0.0, 0.0), pose(0.2, 0.0, PI)]);
        let d0 = mean_to_centroid_n(&done);
        let out = done.step(&[[0.0, 0.0], [1.0, 0.0]]);
        assert!(out.terminated);
        let expected = -phi(d0) - rewards::STEP_COST + rewards::COMPLETION;
        assert!(
            (out.reward - expected).abs() < 1e-4,
            "{} vs {expected}",
            out.reward
        );
    }

    fn mean_to_centroid_n(e: &Env) -> f32 {
        let c = e.centroid();
        let r = &e.world().robots;
        r.iter().map(|b| (b.position() - c).norm()).sum::<f32>() / r.len() as f32
    }

    #[test]
    fn obstacle_contacts_are_counted() {
        let mut e = env(Task::Navigation, 1);
        let Obstacle::Circle { centre, radius } = e.world().obstacles[0] else {
            panic!("the first obstacle is the circle");
        };
        // Just below the circle obstacle, heading up into it.
        e.set_robots(&[pose(centre.x, centre.y - radius - 0.05, PI / 2.0)]);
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
    fn starts_keep_the_spacing_and_clearances() {
        for task in Task::ALL {
            for (n, episodes) in [(3, 50), (5, 50), (10, 50), (100, 5), (1000, 2)] {
                let mut e = env(task, n);
                for _ in 0..episodes {
                    e.reset();
                    let c = e.config().clone();
                    let p: Vec<Point> = e.world().robots.iter().map(|r| r.position()).collect();
                    let limit = c.arena_half_extent_m - c.start_wall_clearance_m;
                    for (i, a) in p.iter().enumerate() {
                        assert!(a.x.abs() <= limit && a.y.abs() <= limit, "{task} {a:?}");
                        for o in &e.world().obstacles {
                            assert!(o.signed_distance(*a) >= c.start_wall_clearance_m);
                        }
                        for b in &p[i + 1..] {
                            assert!((a - b).norm() >= c.start_spacing_m, "{task} N={n}");
                        }
                    }
                    if task == Task::Rendezvous {
                        // A chain: each robot within sensing range of the one before it.
                        for w in p.windows(2) {
                            assert!((w[0] - w[1]).norm() <= c.sensing_radius_m);
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn observed_velocities_are_pose_differences() {
        let mut e = env(Task::Rendezvous, 2);
        e.set_robots(&[pose(0.0, 0.0, 0.0), pose(0.3, 0.0, PI / 2.0)]);
        // Standing still: no velocity, whatever the command will be.
        let p = e.percept(0);
        assert_eq!(p.twist, Twist::default());
        // Robot 0 drives straight, robot 1 spins in place.
        e.step(&[[1.0, 0.0], [0.0, 1.0]]);
        let before = e.world().robots.clone();
        e.step(&[[1.0, 0.0], [0.0, 1.0]]);
        let now = &e.world().robots;
        let dt = e.config().control_period_s;
        let p = e.percept(0);
        let expected = (now[0].position() - before[0].position()).norm() / dt;
        assert!((p.twist.v - expected).abs() < 1e-4);
        let n = p.neighbours[0];
        let moved = (now[1].position() - before[1].position()) / dt;
        assert!((n.velocity - moved).norm() < 1e-5);
    }

    #[test]
    fn latency_delays_what_robots_see() {
        let mut c = TaskConfig::new(Task::Rendezvous, 2);
        c.pose_latency_steps = 2;
        let mut e = Env::new(c, 3).unwrap();
        e.set_robots(&[pose(0.0, 0.0, 0.0), pose(0.3, 0.0, 0.0)]);
        let start = e.world().robots[0].pose;
        e.step(&[[1.0, 0.0], [0.0, 0.0]]);
        e.step(&[[1.0, 0.0], [0.0, 0.0]]);
        // Two steps late: still the start pose.
        assert_eq!(e.percept(0).pose, start);
        e.step(&[[1.0, 0.0], [0.0, 0.0]]);
        assert!(e.percept(0).pose.position().x > start.position().x);
    }

    #[test]
    fn noise_perturbs_measurements_but_not_the_world() {
        let mut c = TaskConfig::new(Task::Rendezvous, 2);
        c.observation_noise_m = 0.01;
        let mut noisy = Env::new(c, 3).unwrap();
        let mut clean = env(Task::Rendezvous, 2);
        noisy.set_robots(&[pose(0.0, 0.0, 0.0), pose(0.3, 0.0, 0.0)]);
        clean.set_robots(&[pose(0.0, 0.0, 0.0), pose(0.3, 0.0, 0.0)]);
        noisy.step(&[[0.5, 0.0]; 2]);
        clean.step(&[[0.5, 0.0]; 2]);
        assert_eq!(noisy.world().robots, clean.world().robots);
        let err = (noisy.percept(0).pose.position() - clean.percept(0).pose.position()).norm();
        assert!(err > 0.0 && err < 0.06, "{err}");
    }

    #[test]
    fn the_arena_grows_with_a_team_beyond_ten_at_the_same_density() {
        for n in [1, 3, 5, 10] {
            let c = TaskConfig::new(Task::Navigation, n);
            assert_eq!(
                (c.arena_half_extent_m, c.episode_limit),
                (1.5, 1000),
                "N={n}"
            );
        }
        for n in [11, 40, 100, 1000] {
            let c = TaskConfig::new(Task::Navigation, n);
            let side = 2.0 * c.arena_half_extent_m;
            let per_robot = side * side / n as f32;
            assert!(
                (per_robot - 0.9).abs() < 1e-3,
                "N={n}: {per_robot} m^2 per robot"
            );
            assert!(c.episode_limit > 1000);
            c.validate().unwrap();
        }
        let mut c = TaskConfig::new(Task::Rendezvous, 200);
        c.arena_half_extent_m = 1.5;
        let refused = c.validate().unwrap_err().to_string();
        assert!(refused.contains("do not fit"), "{refused}");
        assert!(TaskConfig::new(Task::Rendezvous, 5000).validate().is_err());
    }

    #[test]
    fn large_teams_sense_the_neighbours_every_pair_would() {
        for task in Task::ALL {
            let n = 100;
            let mut e = env(task, n);
            let actions: Vec<[f32; 2]> =
                (0..n).map(|i| [0.8, (i % 7) as f32 / 7.0 - 0.5]).collect();
            for _ in 0..20 {
                e.step(&actions);
            }
            let r2 = e.config().sensing_radius_m.powi(2);
            let mut seen = 0;
            for i in 0..n {
                let here = e.world().robots[i].position();
                let expected: Vec<Point> = (e.world().robots.iter().enumerate())
                    .filter(|(j, b)| *j != i && (b.position() - here).norm_squared() <= r2)
                    .map(|(_, b)| b.position())
                    .collect();
                let got: Vec<Point> = (e.percept(i).neighbours.iter())
                    .map(|b| b.pose.position())
                    .collect();
                assert_eq!(got, expected, "{task}: robot {i}'s neighbours");
                seen += got.len();
            }
            assert!(seen > n, "{task}: robots see each other ({seen} sightings)");
        }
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
