//! Checkpoints: everything needed to resume a run or export its policy, in one MessagePack
//! file (`checkpoint.mpk` in the run directory), replaced atomically after each write.

use crate::TrainError;
use crate::config::TrainConfig;
use crate::mappo::{Trainer, TrainerState};
use crate::nets::{Actor, Critic, to_vec};
use crate::value_norm::ValueNorm;
use burn::optim::{ModuleOptimizer, OptimizerRecord};
use burn::tensor::{Bytes, Device};
use hcswarm_bundle::onnx::{Activation, Dense, Mlp};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Format of the checkpoint file this build writes and reads.
pub const CHECKPOINT_FORMAT: u32 = 1;

/// File name of the latest checkpoint inside a run directory.
pub const CHECKPOINT_FILE: &str = "checkpoint.mpk";

/// A saved run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Checkpoint {
    pub format: u32,
    pub config: TrainConfig,
    pub update: usize,
    pub env_steps: u64,
    pub wall_s: f64,
    pub actor: MlpWeights,
    pub log_std: Vec<f32>,
    pub critic: MlpWeights,
    pub value_norm: ValueNorm,
    #[serde(with = "serde_bytes")]
    pub actor_optim: Vec<u8>,
    #[serde(with = "serde_bytes")]
    pub critic_optim: Vec<u8>,
}

/// An MLP's weights in the bundle layout (`[inputs, outputs]` row-major per layer).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MlpWeights {
    pub sizes: Vec<usize>,
    pub tanh_hidden: bool,
    pub tanh_output: bool,
    pub weights: Vec<Vec<f32>>,
    pub biases: Vec<Vec<f32>>,
}

impl MlpWeights {
    fn from_mlp(mlp: &Mlp) -> Self {
        let mut sizes = vec![mlp.input_size()];
        sizes.extend(mlp.layers.iter().map(|l| l.outputs));
        Self {
            sizes,
            tanh_hidden: mlp.hidden_activation == Activation::Tanh,
            tanh_output: mlp.output_activation == Some(Activation::Tanh),
            weights: mlp.layers.iter().map(|l| l.weight.clone()).collect(),
            biases: mlp.layers.iter().map(|l| l.bias.clone()).collect(),
        }
    }

    /// The network, after checking every layer's shape.
    pub fn to_mlp(&self) -> Result<Mlp, String> {
        let layers = self.sizes.len().saturating_sub(1);
        if layers == 0 || self.weights.len() != layers || self.biases.len() != layers {
            return Err(format!(
                "{} layer sizes for {} weight matrices",
                self.sizes.len(),
                self.weights.len()
            ));
        }
        let dense = (0..layers)
            .map(|i| {
                let (inputs, outputs) = (self.sizes[i], self.sizes[i + 1]);
                if self.weights[i].len() != inputs * outputs || self.biases[i].len() != outputs {
                    return Err(format!(
                        "layer {i} does not hold {inputs} x {outputs} weights"
                    ));
                }
                if self.weights[i]
                    .iter()
                    .chain(&self.biases[i])
                    .any(|v| !v.is_finite())
                {
                    return Err(format!("layer {i} holds non-finite weights"));
                }
                Ok(Dense {
                    inputs,
                    outputs,
                    weight: self.weights[i].clone(),
                    bias: self.biases[i].clone(),
                })
            })
            .collect::<Result<_, _>>()?;
        Ok(Mlp {
            layers: dense,
            hidden_activation: if self.tanh_hidden {
                Activation::Tanh
            } else {
                Activation::Relu
            },
            output_activation: self.tanh_output.then_some(Activation::Tanh),
        })
    }
}

impl Checkpoint {
    /// Snapshot of a trainer between updates.
    pub fn of(trainer: &Trainer) -> Result<Self, String> {
        let (actor_optim, critic_optim) = trainer.optimisers();
        let encode = |o: &ModuleOptimizer| {
            o.to_record()
                .into_bytes()
                .map(|b| b.to_vec())
                .map_err(|e| format!("optimiser state: {e:?}"))
        };
        Ok(Self {
            format: CHECKPOINT_FORMAT,
            config: trainer.config().clone(),
            update: trainer.updates_done(),
            env_steps: trainer.env_steps(),
            wall_s: trainer.wall_s(),
            actor: MlpWeights::from_mlp(&trainer.actor().mean.to_bundle()),
            log_std: to_vec(trainer.actor().log_std.val()),
            critic: MlpWeights::from_mlp(&trainer.critic().value.to_bundle()),
            value_norm: trainer.value_norm().clone(),
            actor_optim: encode(actor_optim)?,
            critic_optim: encode(critic_optim)?,
        })
    }

    /// Writes to `path` through a temporary file and a rename, so a crash never leaves half
    /// a checkpoint.
    pub fn save(&self, path: &Path) -> Result<(), TrainError> {
        let bytes =
            rmp_serde::to_vec_named(self).map_err(|e| checkpoint_error(path, e.to_string()))?;
        let tmp = path.with_extension("mpk.tmp");
        std::fs::write(&tmp, bytes).map_err(|source| io_error(&tmp, source))?;
        std::fs::rename(&tmp, path).map_err(|source| io_error(path, source))
    }

    /// Reads and checks a checkpoint file (or `DIR/checkpoint.mpk` when `path` is a directory).
    pub fn load(path: &Path) -> Result<Self, TrainError> {
        let path = if path.is_dir() {
            path.join(CHECKPOINT_FILE)
        } else {
            path.to_owned()
        };
        let bytes = std::fs::read(&path).map_err(|source| io_error(&path, source))?;
        let ckpt: Self = rmp_serde::from_slice(&bytes)
            .map_err(|e| checkpoint_error(&path, format!("not a checkpoint of this build: {e}")))?;
        if ckpt.format != CHECKPOINT_FORMAT {
            return Err(checkpoint_error(
                &path,
                format!(
                    "format {} (this build reads {CHECKPOINT_FORMAT})",
                    ckpt.format
                ),
            ));
        }
        ckpt.config.validate()?;
        ckpt.actor
            .to_mlp()
            .map_err(|e| checkpoint_error(&path, format!("actor: {e}")))?;
        ckpt.critic
            .to_mlp()
            .map_err(|e| checkpoint_error(&path, format!("critic: {e}")))?;
        if ckpt.log_std.len() != 2 || ckpt.log_std.iter().any(|v| !v.is_finite()) {
            return Err(checkpoint_error(
                &path,
                "log_std must be two finite numbers".into(),
            ));
        }
        Ok(ckpt)
    }

    /// The actor's deterministic network (the one a bundle exports).
    pub fn actor_mlp(&self) -> Mlp {
        self.actor.to_mlp().expect("checked on load")
    }

    /// The trainer state to resume from, on `device` (an autodiff device).
    pub fn into_state(self, device: &Device) -> Result<TrainerState, TrainError> {
        let decode = |bytes: Vec<u8>| {
            OptimizerRecord::from_bytes(Bytes::from_bytes_vec(bytes)).map_err(|e| {
                TrainError::Checkpoint {
                    path: "<checkpoint>".into(),
                    message: format!("optimiser state: {e:?}"),
                }
            })
        };
        let adam = crate::mappo::adam(&self.config);
        Ok(TrainerState {
            actor: Actor::from_parts(&self.actor_mlp(), &self.log_std, device),
            critic: Critic::from_parts(&self.critic.to_mlp().expect("checked on load"), device),
            actor_optim: adam.clone().load_record(decode(self.actor_optim)?),
            critic_optim: adam.load_record(decode(self.critic_optim)?),
            value_norm: self.value_norm,
            update: self.update,
            env_steps: self.env_steps,
            wall_s: self.wall_s,
        })
    }
}

fn checkpoint_error(path: &Path, message: String) -> TrainError {
    TrainError::Checkpoint {
        path: path.display().to_string(),
        message,
    }
}

pub(crate) fn io_error(path: &Path, source: std::io::Error) -> TrainError {
    TrainError::Io {
        path: path.display().to_string(),
        source,
    }
}
