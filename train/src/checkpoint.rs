//! Checkpoints: everything needed to resume a run or export its policy, in one MessagePack
//! file (`checkpoint.mpk` in the run directory), replaced atomically after each write.

use crate::TrainError;
use crate::config::Algorithm;
use crate::config::TrainConfig;
use crate::hcmarl::Consensus;
use crate::nets::{Actor, Critic, to_vec};
use crate::trainer::{ActingConsensus, ActingNets, Trainer, TrainerState};
use crate::value_norm::ValueNorm;
use burn::module::Module;
use burn::optim::{ModuleOptimizer, OptimizerRecord};
use burn::tensor::{Bytes, Device};
use hcswarm_bundle::onnx::{Activation, AttentionWeights, Dense, Mlp};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Format of the checkpoint file this build writes (it reads format 1, MAPPO's, too).
pub const CHECKPOINT_FORMAT: u32 = 2;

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
    /// HAPPO: actors 1 to N - 1 (actor 0 is `actor`).
    #[serde(default)]
    pub more_actors: Vec<ActorWeights>,
    /// HC-MARL: builders, teachers, centres and attention.
    #[serde(default)]
    pub consensus: Option<ConsensusWeights>,
}

/// One more actor and its optimiser state.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ActorWeights {
    pub mean: MlpWeights,
    pub log_std: Vec<f32>,
    #[serde(with = "serde_bytes")]
    pub optim: Vec<u8>,
}

/// HC-MARL's consensus state.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ConsensusWeights {
    pub students: Vec<MlpWeights>,
    pub teachers: Vec<MlpWeights>,
    pub centers: Vec<Vec<f32>>,
    /// Class embedding, layer embedding, query, key, value and output projections
    /// (`AttentionWeights::into_tensors` order; six tensors, checked on load).
    pub attention: Vec<Vec<f32>>,
    #[serde(with = "serde_bytes")]
    pub student_optim: Vec<u8>,
    #[serde(with = "serde_bytes")]
    pub attention_optim: Vec<u8>,
}

impl ConsensusWeights {
    /// The attention's weights (a loaded checkpoint holds six tensors).
    pub fn attention_weights(&self) -> AttentionWeights {
        let tensors: [Vec<f32>; 6] = self
            .attention
            .clone()
            .try_into()
            .expect("six tensors, checked on load");
        AttentionWeights::from_tensors(tensors)
    }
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
    pub fn from_mlp(mlp: &Mlp) -> Self {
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
        let (actor_optims, critic_optim) = trainer.optimisers();
        let encode = |o: &ModuleOptimizer| {
            o.to_record()
                .into_bytes()
                .map(|b| b.to_vec())
                .map_err(|e| format!("optimiser state: {e:?}"))
        };
        let actors = trainer.actors();
        let more_actors = actors[1..]
            .iter()
            .zip(&actor_optims[1..])
            .map(|(a, o)| {
                Ok(ActorWeights {
                    mean: MlpWeights::from_mlp(&a.mean.to_bundle()),
                    log_std: to_vec(a.log_std.val()),
                    optim: encode(o)?,
                })
            })
            .collect::<Result<_, String>>()?;
        let consensus = trainer
            .consensus()
            .map(|c| {
                Ok::<_, String>(ConsensusWeights {
                    students: c
                        .students()
                        .layers
                        .iter()
                        .map(|s| MlpWeights::from_mlp(&s.to_bundle()))
                        .collect(),
                    teachers: c.teachers.iter().map(MlpWeights::from_mlp).collect(),
                    centers: c.centers.clone(),
                    attention: c.attention().values().into_tensors().to_vec(),
                    student_optim: encode(&c.student_optim)?,
                    attention_optim: encode(&c.attention_optim)?,
                })
            })
            .transpose()?;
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
            actor_optim: encode(&actor_optims[0])?,
            critic_optim: encode(critic_optim)?,
            more_actors,
            consensus,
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
        if !(1..=CHECKPOINT_FORMAT).contains(&ckpt.format) {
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
        ckpt.check_algorithm()
            .map_err(|message| checkpoint_error(&path, message))?;
        Ok(ckpt)
    }

    /// The networks the algorithm needs are there, with the right shapes.
    fn check_algorithm(&self) -> Result<(), String> {
        let c = &self.config;
        if self.more_actors.len() + 1 != c.actor_count() {
            return Err(format!(
                "{} actors for a {} run of {} agents",
                self.more_actors.len() + 1,
                c.algo.name(),
                c.agents
            ));
        }
        for (i, a) in self.more_actors.iter().enumerate() {
            a.mean
                .to_mlp()
                .map_err(|e| format!("actor {}: {e}", i + 1))?;
            if a.log_std.len() != 2 || a.log_std.iter().any(|v| !v.is_finite()) {
                return Err(format!(
                    "actor {}: log_std must be two finite numbers",
                    i + 1
                ));
            }
        }
        match (&self.consensus, c.algo == Algorithm::Hcmarl) {
            (None, false) => Ok(()),
            (Some(_), false) => Err("a consensus in a run that is not hcmarl".into()),
            (None, true) => Err("an hcmarl run without its consensus".into()),
            (Some(k), true) => {
                let cc = &c.consensus;
                let (l, kk, e) = (cc.layers, cc.classes, cc.size);
                let sizes_ok = k.students.len() == l
                    && k.teachers.len() == l
                    && k.centers.len() == l
                    && k.centers.iter().all(|v| v.len() == kk)
                    && k.attention.len() == 6
                    && k.attention[0].len() == kk * e
                    && k.attention[1].len() == l * e
                    && k.attention[2..].iter().all(|w| w.len() == e * e);
                if !sizes_ok {
                    return Err("the consensus does not match its configuration".into());
                }
                for (i, w) in k.students.iter().chain(&k.teachers).enumerate() {
                    w.to_mlp()
                        .map_err(|e| format!("consensus network {i}: {e}"))?;
                }
                decode(&k.student_optim)?;
                decode(&k.attention_optim)?;
                Ok(())
            }
        }
    }

    /// Every actor's deterministic network and log standard deviation, by agent index.
    pub fn actor_parts(&self) -> Vec<(Mlp, Vec<f32>)> {
        std::iter::once((self.actor_mlp(), self.log_std.clone()))
            .chain(
                self.more_actors
                    .iter()
                    .map(|a| (a.mean.to_mlp().expect("checked on load"), a.log_std.clone())),
            )
            .collect()
    }

    /// The consensus network as the bundle exports it (HC-MARL), straight from the saved
    /// weights.
    pub fn consensus_net(&self) -> Option<hcswarm_bundle::onnx::ConsensusNet> {
        let k = self.consensus.as_ref()?;
        let c = &self.config.consensus;
        Some(hcswarm_bundle::onnx::ConsensusNet {
            obs_dim: self.actor.sizes[0] - c.size,
            spec: c.spec(),
            heads: c.heads,
            students: k
                .students
                .iter()
                .map(|w| w.to_mlp().expect("checked on load"))
                .collect(),
            attention: k.attention_weights(),
        })
    }

    /// HC-MARL's consensus restored on `device`, with its optimiser states.
    fn consensus(&self, device: &Device) -> Result<Option<Consensus>, String> {
        let Some(k) = self.consensus.as_ref() else {
            return Ok(None);
        };
        let mlps = |v: &[MlpWeights]| {
            v.iter()
                .map(|w| w.to_mlp().expect("checked on load"))
                .collect::<Vec<_>>()
        };
        let attention = k.attention_weights();
        let adam = || burn::optim::AdamConfig::new().init();
        Ok(Some(Consensus::from_parts(
            &self.config.consensus,
            self.actor.sizes[0] - self.config.consensus.size,
            &mlps(&k.students),
            mlps(&k.teachers),
            k.centers.clone(),
            &attention,
            adam().load_record(decode(&k.student_optim)?),
            adam().load_record(decode(&k.attention_optim)?),
            device,
        )))
    }

    /// The networks acting deterministically, as evaluation runs them.
    pub fn acting(&self) -> ActingNets {
        let device = Device::flex().autodiff();
        ActingNets {
            actors: self
                .actor_parts()
                .iter()
                .enumerate()
                .map(|(i, (mean, log_std))| Actor::from_parts(mean, log_std, i, &device).valid())
                .collect(),
            critic: Critic::from_parts(&self.critic.to_mlp().expect("checked on load"), &device)
                .valid(),
            consensus: self.consensus(&device).expect("checked on load").map(|c| {
                ActingConsensus::new(
                    c.config.clone(),
                    c.obs_dim,
                    c.students().valid(),
                    c.attention().valid(),
                )
            }),
        }
    }

    /// The actor's deterministic network (the one a bundle exports).
    pub fn actor_mlp(&self) -> Mlp {
        self.actor.to_mlp().expect("checked on load")
    }

    /// The trainer state to resume from, on `device` (an autodiff device).
    pub fn into_state(self, device: &Device) -> Result<TrainerState, TrainError> {
        let optim_error = |e: String| TrainError::Checkpoint {
            path: "<checkpoint>".into(),
            message: e,
        };
        let adam = crate::ppo::adam(self.config.adam_eps);
        let mut actors = Vec::new();
        let mut actor_optims = Vec::new();
        let optims =
            std::iter::once(&self.actor_optim).chain(self.more_actors.iter().map(|a| &a.optim));
        for (i, ((mean, log_std), optim)) in self.actor_parts().into_iter().zip(optims).enumerate()
        {
            actors.push(Actor::from_parts(&mean, &log_std, i, device));
            actor_optims.push(
                adam.clone()
                    .load_record(decode(optim).map_err(optim_error)?),
            );
        }
        let consensus = self.consensus(device).map_err(optim_error)?;
        Ok(TrainerState {
            actors,
            critic: Critic::from_parts(&self.critic.to_mlp().expect("checked on load"), device),
            consensus,
            actor_optims,
            critic_optim: adam.load_record(decode(&self.critic_optim).map_err(optim_error)?),
            value_norm: self.value_norm,
            update: self.update,
            env_steps: self.env_steps,
            wall_s: self.wall_s,
        })
    }
}

fn decode(bytes: &[u8]) -> Result<OptimizerRecord, String> {
    OptimizerRecord::from_bytes(Bytes::from_bytes_vec(bytes.to_vec()))
        .map_err(|e| format!("optimiser state: {e:?}"))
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
