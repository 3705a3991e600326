//! hcswarm's bundled E-puck2 simulator; no I/O.
//!
//! - [`World`]: arena, obstacles and differential-drive robots with counted collisions.
//! - [`Env`]: one environment of a [`Task`](hcswarm_core::Task) with its rewards and
//!   completion rule; [`TaskConfig`] holds the documented defaults.
//! - [`BatchedEnv`]: B environments in flat arrays for training, parallel over environments.
//! - [`LocalPolicy`], [`OraclePolicy`], [`RandomPolicy`], [`run_episode`]: the baselines
//!   that measure each task's room for cooperation, and the episode loop.
//! - [`SafeTeam`], [`TeamFilter`]: any policy through one safety filter per robot, as on the floor.
//! - [`evaluate`]: seeded episodes of a team policy, with or without the filters ([`EvalReport`]).
//! - The task contract ([`TaskConfig`], the layout, [`Scene`], [`safety_config`]) is
//!   `hcswarm_task`'s, re-exported here.
//! - [`Recording`]: SVG, PNG and GIF pictures of an episode.
//!
//! ```
//! use hcswarm_core::Task;
//! use hcswarm_safety::SafetyConfig;
//! use hcswarm_sim::{Env, OraclePolicy, SafeTeam, TaskConfig, run_episode};
//!
//! let mut env = Env::new(TaskConfig::new(Task::Rendezvous, 3), 1).unwrap();
//! let mut team = SafeTeam::new(Box::new(OraclePolicy::new()), SafetyConfig::default());
//! let info = run_episode(&mut env, &mut team, None);
//! assert!(info.success && info.collisions == 0);
//! ```

pub mod batch;
pub mod env;
pub mod eval;
pub mod grid;
pub mod policy;
pub mod render;
pub mod rewards;
pub mod safe;
pub mod stats;
pub mod world;

pub use batch::{BatchedEnv, EpisodeInfo, env_seed};
pub use env::{Env, Prey, StepOutcome};
pub use eval::{EvalReport, evaluate, evaluate_recorded};
// The task contract the simulator is built on, under the simulator's name too.
pub use hcswarm_task::{
    DENSITY_TEAM, Gap, MAX_AGENTS, Obstacle, Scene, TaskConfig, TaskError, Tracked,
    navigation_gaps, navigation_obstacles, navigation_tile_half_width, navigation_tiles,
    nearest_wall_point, safety_config,
};
pub use policy::{LocalPolicy, OraclePolicy, PolicyInput, RandomPolicy, TeamPolicy, run_episode};
pub use render::{Frame, Recording};
pub use safe::{FilterCounts, SafeTeam, TeamFilter};
pub use stats::EpisodeStats;
pub use world::{Contacts, RobotBody, World};

/// Errors of the simulator's public API.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A task parameter is out of range.
    #[error(transparent)]
    Task(#[from] TaskError),
    /// A simulator parameter (not the task's) is out of range.
    #[error("invalid simulator configuration: {0}")]
    Config(String),
    /// The action array does not have `B * N * 2` entries.
    #[error("actions must hold B * N * 2 = {expected} values, got {got}")]
    ActionShape { expected: usize, got: usize },
}
