//! What a robot needs of a task without simulating it; no I/O.
//!
//! The simulator and every robot's runtime share this contract, so a runtime on the floor
//! builds no simulator:
//!
//! - [`TaskConfig`]: one task instance's parameters with their documented defaults.
//! - [`layout`]: the arena and Navigation's obstacles and gaps, for any arena size.
//! - [`safety_config`]: the safety filter's configuration for the task's robots.
//! - [`Scene`] and [`Tracked`]: the percept a robot assembles from tracked poses, by the
//!   simulator's rules.
//!
//! ```
//! use hcswarm_core::Task;
//! use hcswarm_task::{Scene, TaskConfig, safety_config};
//!
//! let config = TaskConfig::new(Task::Navigation, 3);
//! config.validate().unwrap();
//! assert_eq!(Scene::for_task(&config, None).obstacles.len(), 2);
//! assert!(safety_config(&config).max_speed > 0.12);
//! ```

pub mod config;
pub mod layout;
pub mod scene;

pub use config::{DENSITY_TEAM, MAX_AGENTS, TaskConfig};
pub use hcswarm_core::Obstacle;
pub use layout::{
    Gap, navigation_gaps, navigation_obstacles, navigation_tile_half_width, navigation_tiles,
    nearest_wall_point,
};
pub use scene::{Scene, Tracked};

use hcswarm_safety::SafetyConfig;

/// Why a task configuration cannot make a world.
#[derive(Debug, thiserror::Error)]
pub enum TaskError {
    /// A parameter is out of range; the message names it and its bound.
    #[error("invalid task configuration: {0}")]
    Invalid(String),
}

/// The ids of a team of `n` robots: `robot-0` .. `robot-{n-1}`.
pub fn default_robot_ids(n: usize) -> Vec<String> {
    (0..n).map(|i| format!("robot-{i}")).collect()
}

/// The filter's defaults for the robots of `task`: their body radius, projection distance
/// and top speed.
pub fn safety_config(task: &TaskConfig) -> SafetyConfig {
    SafetyConfig {
        body_radius_m: task.calibration.body_radius_m,
        projection_distance_m: task.projection_distance_m,
        max_speed: task.calibration.top_speed(),
        ..SafetyConfig::default()
    }
}
