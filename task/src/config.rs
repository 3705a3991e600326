//! Task parameters with their documented defaults.

use hcswarm_core::{Calibration, DEFAULT_PROJECTION_DISTANCE_M, EncoderConfig, Task};
use serde::{Deserialize, Serialize};

/// The team size whose density larger teams keep: the arena of [`TaskConfig::new`] holds
/// this many robots in 3 m x 3 m, and grows with a larger team so its area per robot stays
/// the same (the largest team the bundled models' settings were trained at).
pub const DENSITY_TEAM: usize = 10;

/// The largest team a task takes (the policy server keeps histories for as many robots).
pub const MAX_AGENTS: usize = 4096;

/// Every parameter of one task instance. [`TaskConfig::new`] gives the defaults, chosen so a
/// good policy completes each task in a few hundred control steps (docs/results/REPORT.md
/// has the measured figures) and the episode limit leaves a weak learner room to finish.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskConfig {
    pub task: Task,
    /// Robots in the team, 1 to [`MAX_AGENTS`]; the paper uses 3, 5 and 10.
    pub n_agents: usize,
    /// Half the side of the square arena. By default 1.5 m (a 3 m x 3 m arena) for up to
    /// [`DENSITY_TEAM`] robots, `1.5 sqrt(N / 10)` m beyond (the same area per robot: 15.0 m
    /// for 1000). Navigation's obstacles, gaps and target line, the prey's arena and every
    /// start region are laid out in proportion to it.
    pub arena_half_extent_m: f32,
    /// Neighbours, prey, walls and obstacles farther than this are not observed.
    /// By default 0.6 m, a fifth of the arena's side.
    pub sensing_radius_m: f32,
    /// Control period. By default 0.1 s (10 Hz).
    pub control_period_s: f32,
    /// Integration sub-steps per control period. By default 4.
    pub substeps: u32,
    /// Control steps before an episode is truncated. By default 1000 (100 s), times the
    /// arena's growth for teams beyond [`DENSITY_TEAM`] (the distances grow with it).
    pub episode_limit: u32,
    /// Standard deviation of multiplicative wheel-speed noise, drawn per wheel and control
    /// step. By default 0 (noise off).
    pub actuation_noise: f32,
    /// Standard deviation of the Gaussian error on every measured position (robots and
    /// prey), per axis and control step, in metres. By default 0 (noise off).
    pub observation_noise_m: f32,
    /// Standard deviation of the Gaussian error on every measured heading, in radians.
    /// By default 0 (noise off).
    pub observation_heading_noise_rad: f32,
    /// Robots observe poses this many control steps old. By default 0.
    pub pose_latency_steps: u32,
    /// The progress term is `progress_discount * Phi(s') - Phi(s)` (docs/tasks.md). At a
    /// trainer's own gamma it is exactly potential-based shaping; at 1 it adds a per-step
    /// penalty `(1 - gamma) * PROGRESS * D / A` for the distance still to go. By default 1.
    pub progress_discount: f32,
    /// Robot parameters. By default [`Calibration::E_PUCK2`].
    pub calibration: Calibration,
    /// Distance of the controlled point ahead of the axle. By default 0.03 m.
    pub projection_distance_m: f32,
    /// Smallest distance between two robots' centres at the start. By default 0.22 m: the
    /// safety filter's 0.154 m between projected points plus two projection distances,
    /// so no episode starts inside the filter's margin, whatever the headings.
    pub start_spacing_m: f32,
    /// Smallest distance from a robot's centre to a wall or obstacle at the start.
    /// By default 0.12 m: the filter's 0.077 m for the projected point plus the projection
    /// distance, and a little room.
    pub start_wall_clearance_m: f32,
    /// Prey speed while fleeing, as a fraction of the robots' top speed. By default 1.0:
    /// as fast as a predator, and holonomic, so one predator alone rarely catches it.
    pub prey_speed_fraction: f32,
    /// Prey speed while wandering between waypoints, as a fraction of the top speed.
    /// By default 0.5.
    pub prey_wander_fraction: f32,
    /// The prey flees predators closer than this. By default 0.5 m.
    pub prey_flee_radius_m: f32,
    /// While fleeing, the prey turns away from walls closer than this. By default 0.4 m.
    pub prey_wall_reach_m: f32,
    /// The prey starts at least this far from every predator. By default 0.8 m.
    pub prey_start_distance_m: f32,
}

impl TaskConfig {
    /// The defaults for `task` with `n_agents` robots.
    pub fn new(task: Task, n_agents: usize) -> Self {
        let growth = Self::arena_growth(n_agents);
        Self {
            task,
            n_agents,
            arena_half_extent_m: 1.5 * growth,
            sensing_radius_m: 0.6,
            control_period_s: 0.1,
            substeps: 4,
            episode_limit: (1000.0 * growth).round() as u32,
            actuation_noise: 0.0,
            observation_noise_m: 0.0,
            observation_heading_noise_rad: 0.0,
            pose_latency_steps: 0,
            progress_discount: 1.0,
            calibration: Calibration::E_PUCK2,
            projection_distance_m: DEFAULT_PROJECTION_DISTANCE_M,
            start_spacing_m: 0.22,
            start_wall_clearance_m: 0.12,
            prey_speed_fraction: 1.25,
            prey_wander_fraction: 0.5,
            prey_flee_radius_m: 0.8,
            prey_wall_reach_m: 0.4,
            prey_start_distance_m: 0.8,
        }
    }

    /// How much longer the default arena's side is for a team of `n_agents`: 1 up to
    /// [`DENSITY_TEAM`] robots, `sqrt(N / DENSITY_TEAM)` beyond.
    pub fn arena_growth(n_agents: usize) -> f32 {
        (n_agents as f32 / DENSITY_TEAM as f32).sqrt().max(1.0)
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
    /// `0.1 + 0.1 sqrt(N)` m (0.27 m for 3 robots, 0.32 m for 5, 0.42 m for 10), room for
    /// the team at the spacing the safety filter keeps (about 0.2 m between centres).
    pub fn gather_radius_m(&self) -> f32 {
        0.1 + 0.1 * (self.n_agents as f32).sqrt()
    }

    /// Radius of Navigation's target region: `0.2 + 0.1 sqrt(N)` m (0.37 m for 3 robots,
    /// 0.52 m for 10): the task is passing the gaps, not packing, so the region holds the
    /// team at the safety filter's spacing with room to spare.
    pub fn target_radius_m(&self) -> f32 {
        0.2 + 0.1 * (self.n_agents as f32).sqrt()
    }

    /// Predator-Prey completes when a predator's centre is this close to the prey's:
    /// two body radii plus 2 cm.
    pub fn capture_distance_m(&self) -> f32 {
        2.0 * self.calibration.body_radius_m + 0.02
    }

    /// Checks that the numbers make a world.
    pub fn validate(&self) -> Result<(), crate::TaskError> {
        let bad = |what: &str| Err(crate::TaskError::Invalid(what.to_owned()));
        if self.n_agents == 0 {
            return bad("n_agents must be at least 1");
        }
        if self.n_agents > MAX_AGENTS {
            return bad(&format!("n_agents must be at most {MAX_AGENTS}"));
        }
        let positive = [
            ("arena_half_extent_m", self.arena_half_extent_m),
            ("sensing_radius_m", self.sensing_radius_m),
            ("control_period_s", self.control_period_s),
            ("projection_distance_m", self.projection_distance_m),
            ("prey_speed_fraction", self.prey_speed_fraction),
            ("prey_wander_fraction", self.prey_wander_fraction),
            ("prey_wall_reach_m", self.prey_wall_reach_m),
            ("progress_discount", self.progress_discount),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(&format!("{name} must be a positive number, got {v}"));
            }
        }
        let non_negative = [
            ("actuation_noise", self.actuation_noise),
            ("observation_noise_m", self.observation_noise_m),
            (
                "observation_heading_noise_rad",
                self.observation_heading_noise_rad,
            ),
            ("start_spacing_m", self.start_spacing_m),
            ("start_wall_clearance_m", self.start_wall_clearance_m),
            ("prey_flee_radius_m", self.prey_flee_radius_m),
            ("prey_start_distance_m", self.prey_start_distance_m),
        ];
        for (name, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return bad(&format!("{name} must be >= 0, got {v}"));
            }
        }
        if self.progress_discount > 1.0 {
            return bad(&format!(
                "progress_discount must be in (0, 1], got {}",
                self.progress_discount
            ));
        }
        if self.arena_half_extent_m < 0.75 {
            return bad("arena_half_extent_m must be at least 0.75 m for the task layouts");
        }
        if self.substeps == 0 || self.episode_limit == 0 {
            return bad("substeps and episode_limit must be at least 1");
        }
        if self.pose_latency_steps > 100 {
            return bad("pose_latency_steps must be at most 100");
        }
        // The starts must fit: the team's discs in a fraction of the arena.
        let side = 2.0 * (self.arena_half_extent_m - self.start_wall_clearance_m);
        let need = self.n_agents as f32 * self.start_spacing_m * self.start_spacing_m;
        if need > 0.1 * side * side {
            return bad(&format!(
                "{} robots at start_spacing_m = {} do not fit the start regions of an arena of \
                 half-extent {} m (the default arena grows with the team: leave \
                 arena_half_extent_m at its default)",
                self.n_agents, self.start_spacing_m, self.arena_half_extent_m
            ));
        }
        Ok(())
    }
}
