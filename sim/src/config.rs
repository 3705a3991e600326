//! Task parameters with their documented defaults.

use hcswarm_core::{Calibration, DEFAULT_PROJECTION_DISTANCE_M, EncoderConfig, Task};
use serde::{Deserialize, Serialize};

/// Every parameter of one task instance. [`TaskConfig::new`] gives the defaults, chosen so a
/// good policy completes each task in a few hundred control steps.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskConfig {
    pub task: Task,
    /// Robots in the team. Any N >= 1 works; the paper uses 3, 5 and 10.
    pub n_agents: usize,
    /// Half the side of the square arena. By default 1.0 m (a 2 m x 2 m arena).
    pub arena_half_extent_m: f32,
    /// Neighbours, prey and obstacles farther than this are not observed. By default 0.8 m.
    pub sensing_radius_m: f32,
    /// Control period. By default 0.1 s (10 Hz).
    pub control_period_s: f32,
    /// Integration sub-steps per control period. By default 4.
    pub substeps: u32,
    /// Control steps before an episode is truncated. By default 500 (50 s).
    pub episode_limit: u32,
    /// Standard deviation of multiplicative wheel-speed noise, drawn per wheel and control
    /// step. By default 0 (noise off).
    pub actuation_noise: f32,
    /// Robot parameters. By default [`Calibration::E_PUCK2`].
    pub calibration: Calibration,
    /// Distance of the controlled point ahead of the axle. By default 0.03 m.
    pub projection_distance_m: f32,
    /// Prey speed as a fraction of the robots' top speed. By default 0.5.
    pub prey_speed_fraction: f32,
    /// The prey flees predators closer than this. By default 0.3 m.
    pub prey_flee_radius_m: f32,
}

impl TaskConfig {
    /// The defaults for `task` with `n_agents` robots.
    pub fn new(task: Task, n_agents: usize) -> Self {
        Self {
            task,
            n_agents,
            arena_half_extent_m: 1.0,
            sensing_radius_m: 0.8,
            control_period_s: 0.1,
            substeps: 4,
            episode_limit: 500,
            actuation_noise: 0.0,
            calibration: Calibration::E_PUCK2,
            projection_distance_m: DEFAULT_PROJECTION_DISTANCE_M,
            prey_speed_fraction: 0.5,
            prey_flee_radius_m: 0.3,
        }
    }

    /// The scales the observation encoder uses for this task.
    pub fn encoder(&self) -> EncoderConfig {
        EncoderConfig::new(
            self.sensing_radius_m,
            self.arena_half_extent_m,
            &self.calibration,
        )
    }

    /// Rendezvous completes when every robot is within this distance of the team centroid:
    /// `0.08 + 0.08 sqrt(N)` m (0.22 m for 3 robots, 0.33 m for 10). The team must fit
    /// with the spacing the safety filter keeps (about 0.15 m between robots).
    pub fn gather_radius_m(&self) -> f32 {
        0.08 + 0.08 * (self.n_agents as f32).sqrt()
    }

    /// Radius of Navigation's target region: `0.15 + 0.08 sqrt(N)` m (0.29 m for 3 robots,
    /// 0.40 m for 10), again roomy enough for the safety filter's spacing.
    pub fn target_radius_m(&self) -> f32 {
        0.15 + 0.08 * (self.n_agents as f32).sqrt()
    }

    /// Predator-Prey completes when a predator's centre is this close to the prey's:
    /// two body radii plus 2 cm.
    pub fn capture_distance_m(&self) -> f32 {
        2.0 * self.calibration.body_radius_m + 0.02
    }

    /// Checks that the numbers make a world.
    pub fn validate(&self) -> Result<(), crate::SimError> {
        let bad = |what: &str| Err(crate::SimError::Config(what.to_owned()));
        if self.n_agents == 0 {
            return bad("n_agents must be at least 1");
        }
        if self.n_agents > 64 {
            return bad("n_agents must be at most 64");
        }
        let positive = [
            ("arena_half_extent_m", self.arena_half_extent_m),
            ("sensing_radius_m", self.sensing_radius_m),
            ("control_period_s", self.control_period_s),
            ("projection_distance_m", self.projection_distance_m),
            ("prey_speed_fraction", self.prey_speed_fraction),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(&format!("{name} must be a positive number, got {v}"));
            }
        }
        if self.arena_half_extent_m < 0.5 {
            return bad("arena_half_extent_m must be at least 0.5 m for the task layouts");
        }
        if !(self.actuation_noise.is_finite() && self.actuation_noise >= 0.0) {
            return bad("actuation_noise must be >= 0");
        }
        if self.substeps == 0 || self.episode_limit == 0 {
            return bad("substeps and episode_limit must be at least 1");
        }
        Ok(())
    }
}

/// Reward terms, shared by the whole team each control step. Kept stable: bundled models
/// were trained on them.
pub mod rewards {
    /// Every control step costs this much, so faster completion earns more.
    pub const STEP_COST: f32 = 0.01;
    /// Penalty for each pair of robots in contact during a control step.
    pub const ROBOT_COLLISION: f32 = 0.1;
    /// Penalty for each robot touching a static obstacle during a control step.
    pub const OBSTACLE_COLLISION: f32 = 0.05;
    /// Weight of the potential-based progress term, per arena half-extent of progress.
    pub const PROGRESS: f32 = 5.0;
    /// Bonus on completing the task.
    pub const COMPLETION: f32 = 5.0;
}
