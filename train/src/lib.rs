//! Training for hcswarm: MAPPO, HAPPO and HC-MARL on the batched simulator with burn,
//! evaluation, and export of trained policies as model bundles.
//!
//! A run is a [`Trainer`] stepping updates (rollout, then the algorithm's update);
//! [`run::train`] drives it with checkpoints, metrics and export; [`eval`] scores a policy on
//! seeded episodes. What varies by algorithm is in one module each: [`mappo`] (one shared
//! actor; HC-MARL's update too), [`happo`] (one actor per agent index, sequential), [`hcmarl`]
//! (the consensus HC-MARL adds to MAPPO); [`ppo`] and [`trainer`] are what they share.

pub mod checkpoint;
pub mod config;
pub mod eval;
pub mod export;
pub mod happo;
pub mod hcmarl;
pub mod mappo;
pub mod nets;
pub mod plot;
pub mod ppo;
pub mod rollout;
pub mod run;
pub mod trainer;
pub mod value_norm;

pub use config::{
    Algorithm, ConfigError, ConsensusConfig, CurriculumConfig, TrainConfig, task_config,
};
pub use trainer::{Trainer, TrainerState, UpdateMetrics};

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
    #[error("{path}: another process is training this run (it holds {path}/train.lock)")]
    Busy { path: String },
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
}
