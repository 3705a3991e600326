//! Deterministic evaluation: E seeded episodes of a team policy, reported as the paper does
//! (steps to complete, mean and standard error), with success rate and collisions.

use crate::TrainError;
use crate::checkpoint::Checkpoint;
use crate::nets::{Actor, to_vec};
use burn::tensor::{Device, Tensor, TensorData};
use hcswarm_core::Task;
use hcswarm_sim::{Env, EpisodeStats, PolicyInput, TaskConfig, TeamPolicy, run_episode};
use serde::{Deserialize, Serialize};

/// Figures of an evaluation, as `hcswarm eval --json` prints them and bundles record them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// What was evaluated (a bundle or checkpoint path, or a policy name).
    pub policy: String,
    pub task: Task,
    pub agents: usize,
    /// Seed of the evaluation environment (episodes follow one another from it).
    pub seed: u64,
    #[serde(flatten)]
    pub stats: EpisodeStats,
}

/// Runs `episodes` episodes of `policy` on a fresh environment seeded with `seed`.
pub fn evaluate(
    policy: &mut dyn TeamPolicy,
    name: &str,
    config: TaskConfig,
    episodes: usize,
    seed: u64,
) -> Result<EvalReport, TrainError> {
    let (task, agents) = (config.task, config.n_agents);
    let mut env = Env::new(config, seed)?;
    let infos: Vec<_> = (0..episodes)
        .map(|_| run_episode(&mut env, policy, None))
        .collect();
    Ok(EvalReport {
        policy: name.into(),
        task,
        agents,
        seed,
        stats: EpisodeStats::from_episodes(&infos),
    })
}

/// A checkpoint's actor acting deterministically (its mean action), all robots in one batch.
pub struct CheckpointPolicy {
    actor: Actor,
    device: Device,
    obs_dim: usize,
}

impl CheckpointPolicy {
    pub fn new(ckpt: &Checkpoint) -> Self {
        let device = Device::flex();
        let mean = ckpt.actor_mlp();
        Self {
            obs_dim: mean.input_size(),
            actor: Actor::from_parts(&mean, &ckpt.log_std, &device),
            device,
        }
    }
}

impl TeamPolicy for CheckpointPolicy {
    fn reset(&mut self, _n_agents: usize) {}

    fn act(&mut self, input: &PolicyInput<'_>, actions: &mut [[f32; 2]]) {
        let rows = actions.len();
        let obs = Tensor::<2>::from_data(
            TensorData::new(input.observations.to_vec(), [rows, self.obs_dim]),
            &self.device,
        );
        let out = to_vec(self.actor.act(obs));
        for (a, v) in actions.iter_mut().zip(out.chunks_exact(2)) {
            *a = [v[0], v[1]];
        }
    }
}
