//! Deterministic evaluation: E seeded episodes of a team policy, reported as the paper does
//! (steps to complete, mean and standard error), with success rate and collisions.

use crate::TrainError;
use crate::checkpoint::Checkpoint;
use crate::trainer::ActingNets;
use hcswarm_core::{ObservationHistory, Task};
use hcswarm_sim::{
    Env, EpisodeStats, FilterCounts, PolicyInput, Recording, SafeTeam, TaskConfig, TeamPolicy,
    run_episode, safety_config,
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
    evaluate_recorded(policy, name, config, episodes, seed, safety, false).map(|(report, _)| report)
}

/// [`evaluate`], also recording the first episode when `record` is set.
pub fn evaluate_recorded(
    policy: &mut dyn TeamPolicy,
    name: &str,
    config: TaskConfig,
    episodes: usize,
    seed: u64,
    safety: bool,
    record: bool,
) -> Result<(EvalReport, Option<Recording>), TrainError> {
    let (task, agents) = (config.task, config.n_agents);
    let mut env = Env::new(config, seed)?;
    let run_config = env.config().clone();
    let mut recording = record.then(|| Recording::new(&env));
    let mut run = |team: &mut dyn TeamPolicy| -> Vec<_> {
        (0..episodes)
            .map(|episode| {
                let rec = recording.as_mut().filter(|_| episode == 0);
                run_episode(&mut env, &mut *team, rec)
            })
            .collect()
    };
    let mut filter = None;
    let infos = if safety {
        let mut team = SafeTeam::new(policy, safety_config(&run_config));
        let infos = run(&mut team);
        filter = Some(team.filter.counts);
        infos
    } else {
        run(policy)
    };
    let report = EvalReport {
        policy: name.into(),
        task,
        agents,
        seed,
        safety,
        stats: EpisodeStats::from_episodes(&infos),
        filter,
    };
    Ok((report, recording))
}

/// A checkpoint's networks acting deterministically (the mean action), all robots in one
/// batch, with each robot's history kept by the policy server's rule (HC-MARL).
pub struct CheckpointPolicy {
    nets: ActingNets,
    obs_dim: usize,
    history: usize,
    histories: Vec<ObservationHistory>,
    episode: u64,
    step: u64,
}

impl CheckpointPolicy {
    pub fn new(ckpt: &Checkpoint) -> Self {
        let nets = ckpt.acting();
        let c = &ckpt.config;
        Self {
            obs_dim: hcswarm_core::observation_size(c.task),
            history: nets.consensus.as_ref().map_or(0, |k| k.config.history()),
            nets,
            histories: Vec::new(),
            episode: 0,
            step: 0,
        }
    }
}

impl TeamPolicy for CheckpointPolicy {
    fn reset(&mut self, n_agents: usize) {
        self.histories = vec![ObservationHistory::new(); n_agents];
        self.episode += 1;
        self.step = 0;
    }

    fn act(&mut self, input: &PolicyInput<'_>, actions: &mut [[f32; 2]]) {
        let (n, d, h) = (actions.len(), self.obs_dim, self.history);
        if self.histories.len() != n {
            self.reset(n);
        }
        let mut flat = Vec::with_capacity(n * h * d);
        if h > 0 {
            for (i, history) in self.histories.iter_mut().enumerate() {
                history.push(
                    self.episode,
                    self.step,
                    &input.observations[i * d..(i + 1) * d],
                    h,
                );
                history.extend_into(&mut flat);
            }
        }
        self.step += 1;
        let acted = self.nets.act(input.observations, &flat, n, n);
        for (a, v) in actions.iter_mut().zip(acted.means.chunks_exact(2)) {
            *a = [v[0], v[1]];
        }
    }
}
