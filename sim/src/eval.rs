//! Deterministic evaluation: E seeded episodes of a team policy, reported as the paper does
//! (steps to complete, mean and standard error), with success rate and collisions, with or
//! without each robot's safety filter. The one evaluation loop: `hcswarm sim`, `eval`,
//! `train` and the experiments all run it.

use crate::{
    Env, EpisodeStats, FilterCounts, Recording, SafeTeam, SimError, TaskConfig, TeamPolicy,
    run_episode, safety_config,
};
use hcswarm_core::Task;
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
) -> Result<EvalReport, SimError> {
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
) -> Result<(EvalReport, Option<Recording>), SimError> {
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
