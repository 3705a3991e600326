//! Training for hcswarm: MAPPO on the batched simulator with burn, evaluation, and export of
//! trained policies as model bundles.
//!
//! A run is a [`Trainer`] stepping updates (rollout, then PPO epochs); [`run::train`] drives it
//! with checkpoints, metrics and export; [`eval`] scores a policy on seeded episodes.

pub mod checkpoint;
pub mod config;
pub mod eval;
pub mod export;
pub mod mappo;
pub mod nets;
pub mod plot;
pub mod rollout;
pub mod run;
pub mod value_norm;

pub use config::{Algorithm, ConfigError, TrainConfig};
pub use mappo::{Trainer, TrainerState, UpdateMetrics};

/// Why training, export or evaluation failed.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("simulator: {0}")]
    Sim(#[from] hcswarm_sim::SimError),
    #[error("bundle: {0}")]
    Bundle(#[from] hcswarm_bundle::BundleError),
    #[error("checkpoint {path}: {message}")]
    Checkpoint { path: String, message: String },
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
}
