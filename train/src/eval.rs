//! Deterministic evaluation: E seeded episodes of a team policy, reported as the paper does
//! (steps to complete, mean and standard error), with success rate and collisions.

use crate::TrainError;
use crate::checkpoint::Checkpoint;
use crate::nets::{Actor, to_vec};
use burn::tensor::{Device, Tensor, TensorData};
use hcswarm_core::Task;
use hcswarm_sim::{
    Env, EpisodeStats, FilterCounts, PolicyInput, SafeTeam, TaskConfig, TeamPolicy, run_episode,
    safety_config,
};
use serde::{Deserialize, Serialize};

/// Figures of an evaluation, as `hcswarm eval --json` prints them and bundles record them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// What was evaluated (a bundle or checkpoint path, or a policy name).
    pub policy: String,
    pub task: Task,
    pub agents: usize,
    /// Seed of the evaluation environment (episodes follow one another from it, with the
    /// same starts for every policy).
    pub seed: u64,
    /// Whether every action went through each robot's safety filter.
    #[serde(default)]
    pub safety: bool,
    #[serde(flatten)]
    pub stats: EpisodeStats,
    /// What the filters did (with `safety`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub filter: Option<FilterCounts>,
}

/// Runs `episodes` episodes of `policy` on a fresh environment seeded with `seed`, with or
/// without each robot's safety filter.
pub fn evaluate(
    policy: &mut dyn TeamPolicy,
    name: &str,
    config: TaskConfig,
    episodes: usize,
    seed: u64,
    safety: bool,
) -> Result<EvalReport, TrainError> {
    let (task, agents) = (config.task, config.n_agents);
    let mut env = Env::new(config, seed)?;
    let mut filter = None;
    let infos: Vec<_> = if safety {
        let mut team = SafeTeam::new(policy, safety_config(env.config()));
        let infos = (0..episodes)
            .map(|_| run_episode(&mut env, &mut team, None))
            .collect();
        filter = Some(team.filter.counts);
        infos
    } else {
        (0..episodes)
            .map(|_| run_episode(&mut env, policy, None))
            .collect()
    };
    Ok(EvalReport {
        policy: name.into(),
        task,
        agents,
        seed,
        safety,
        stats: EpisodeStats::from_episodes(&infos),
        filter,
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
