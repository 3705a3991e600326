//! Exported bundles as team policies (for evaluation), and learning curves of run
//! directories.

use anyhow::Result;
use hcswarm_inference::BundlePolicy;
use hcswarm_sim::{PolicyInput, TaskConfig, TeamPolicy};
use hcswarm_train::TrainConfig;
use hcswarm_train::plot::{Curve, plot_learning_curves};
use std::path::{Path, PathBuf};

/// The bundle in `dir` as a team policy, and its task for `agents` robots (by default as
/// trained; 3 for a bundle that does not record it).
pub fn bundle_policy(dir: &Path, agents: Option<usize>) -> Result<(BundleTeam, TaskConfig)> {
    let policy = BundlePolicy::load(dir)?;
    let agents = agents.or(policy.trained_agents()).unwrap_or(3);
    let config = TaskConfig::new(policy.manifest().task, agents);
    Ok((BundleTeam(policy), config))
}

/// A bundle ([`BundlePolicy`], tract) as the simulator's team policy.
pub struct BundleTeam(pub BundlePolicy);

impl TeamPolicy for BundleTeam {
    fn reset(&mut self, n_agents: usize) {
        self.0.reset(n_agents);
    }

    fn act(&mut self, input: &PolicyInput<'_>, actions: &mut [[f32; 2]]) {
        if let Err(e) = self.0.act(input.observations, actions) {
            // The robots without an answer stop, as the runtime does.
            tracing::error!("inference failed: {e}");
        }
    }
}

/// Plots `metric` of the run directories to `out`, runs of one arm (an experiment's
/// `ARM-sSEED` directories) or algorithm, task and team size as one group; returns the number
/// of groups.
pub fn plot_runs(runs: &[PathBuf], metric: &str, out: &Path) -> Result<usize> {
    let mut groups: Vec<(String, Vec<Curve>)> = Vec::new();
    for dir in runs {
        let config = TrainConfig::from_toml_file(&dir.join("config.toml"))?;
        // An experiment's run `ARM-sSEED` is labelled by its arm (controls apart from their
        // algorithm), any other run by its algorithm.
        let arm = dir
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.rsplit_once("-s"))
            .filter(|(_, seed)| !seed.is_empty() && seed.bytes().all(|b| b.is_ascii_digit()))
            .map(|(arm, _)| arm.to_owned());
        let label = format!(
            "{} {} N={}",
            arm.as_deref().unwrap_or(config.algo.name()),
            config.task,
            config.agents
        );
        let curve = Curve::from_metrics_csv(&dir.join("metrics.csv"), metric)?;
        match groups.iter_mut().find(|(l, _)| *l == label) {
            Some((_, curves)) => curves.push(curve),
            None => groups.push((label, vec![curve])),
        }
    }
    plot_learning_curves(&groups, metric, out)?;
    Ok(groups.len())
}
