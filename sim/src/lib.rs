//! hcswarm's bundled E-puck2 simulator; no I/O.
//!
//! - [`World`]: arena, obstacles and differential-drive robots with counted collisions.
//! - [`Env`]: one environment of a [`Task`](hcswarm_core::Task) with its rewards and
//!   completion rule; [`TaskConfig`] holds the documented defaults.
//! - [`BatchedEnv`]: B environments in flat arrays for training, parallel over environments.
//! - [`HeuristicPolicy`], [`RandomPolicy`], [`run_episode`]: baselines and the episode loop.
//! - [`Recording`]: SVG, PNG and GIF pictures of an episode.
//!
//! ```
//! use hcswarm_core::Task;
//! use hcswarm_sim::{Env, HeuristicPolicy, TaskConfig, run_episode};
//!
//! let mut env = Env::new(TaskConfig::new(Task::Rendezvous, 3), 1).unwrap();
//! let info = run_episode(&mut env, &mut HeuristicPolicy::new(), None);
//! assert!(info.success);
//! ```

pub mod batch;
pub mod config;
pub mod env;
pub mod policy;
pub mod render;
pub mod stats;
pub mod world;

pub use batch::{BatchedEnv, EpisodeInfo, env_seed};
pub use config::{TaskConfig, rewards};
pub use env::{Env, Prey, StepOutcome};
pub use hcswarm_core::Obstacle;
pub use policy::{HeuristicPolicy, PolicyInput, RandomPolicy, TeamPolicy, run_episode};
pub use render::{Frame, Recording};
pub use stats::EpisodeStats;
pub use world::{Contacts, RobotBody, World};

/// Errors of the simulator's public API.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A task parameter is out of range.
    #[error("invalid task configuration: {0}")]
    Config(String),
    /// The action array does not have `B * N * 2` entries.
    #[error("actions must hold B * N * 2 = {expected} values, got {got}")]
    ActionShape { expected: usize, got: usize },
}
