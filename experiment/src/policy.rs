//! Exported bundles as team policies (for evaluation), and learning curves of run
//! directories.

use anyhow::{Context, Result};
use hcswarm_bundle::read_bundle;
use hcswarm_policy_server::{BatchInput, Engine, ObservationHistory};
use hcswarm_sim::{PolicyInput, TaskConfig, TeamPolicy};
use hcswarm_train::TrainConfig;
use hcswarm_train::plot::{Curve, plot_learning_curves};
use std::path::{Path, PathBuf};

/// The bundle in `dir` as a team policy, and its task for `agents` robots (by default as
/// trained; 3 for a bundle that does not record it).
pub fn bundle_policy(dir: &Path, agents: Option<usize>) -> Result<(BundlePolicy, TaskConfig)> {
    let name = dir.display();
    let files = read_bundle(dir).with_context(|| format!("reading bundle {name}"))?;
    let trained_agents = files
        .manifest
        .hyperparameters
        .get("agents")
        .and_then(|v| v.as_u64())
        .map(|v| v as usize);
    let engine = Engine::load(&files, None).with_context(|| format!("loading bundle {name}"))?;
    let config = TaskConfig::new(files.manifest.task, agents.or(trained_agents).unwrap_or(3));
    Ok((BundlePolicy::new(engine), config))
}

/// A bundle run by the policy server's engine (tract), with the server's history rule, each
/// robot inferred on its own at batch 1 as the lock-step demo's server does
/// (`--reproducible`): a batched plan's arithmetic can differ from it in the last bit, and
/// how often depends on the CPU's kernels, so only this makes an evaluation the stack's
/// episode on any machine.
pub struct BundlePolicy {
    engine: Engine,
    histories: Vec<ObservationHistory>,
    episode: u64,
    step: u64,
}

impl BundlePolicy {
    fn new(engine: Engine) -> Self {
        Self {
            engine,
            histories: Vec::new(),
            episode: 0,
            step: 0,
        }
    }
}

impl TeamPolicy for BundlePolicy {
    fn reset(&mut self, n_agents: usize) {
        self.histories = vec![ObservationHistory::new(); n_agents];
        self.episode += 1;
        self.step = 0;
    }

    fn act(&mut self, input: &PolicyInput<'_>, actions: &mut [[f32; 2]]) {
        let d = self.engine.manifest().observation.size;
        let h = self.engine.manifest().history;
        let n = actions.len();
        if self.histories.len() != n {
            self.reset(n);
        }
        for (i, history) in self.histories.iter_mut().enumerate() {
            history.push(
                self.episode,
                self.step,
                &input.observations[i * d..(i + 1) * d],
                h,
            );
        }
        self.step += 1;
        let per_index = self.engine.actor_count() > 1;
        let groups: Vec<Vec<usize>> = if per_index {
            (0..n).map(|i| vec![i]).collect()
        } else {
            vec![(0..n).collect()]
        };
        for robots in groups {
            let mut obs = Vec::with_capacity(robots.len() * d);
            let mut history = Vec::with_capacity(robots.len() * h * d);
            for &i in &robots {
                obs.extend_from_slice(&input.observations[i * d..(i + 1) * d]);
                self.histories[i].extend_into(&mut history);
            }
            let batch = BatchInput {
                obs: &obs,
                history: &history,
                batch: robots.len(),
            };
            match self
                .engine
                .infer_each(if per_index { robots[0] } else { 0 }, &batch)
            {
                Ok(out) => {
                    for (&i, a) in robots.iter().zip(out.actions) {
                        actions[i] = a;
                    }
                }
                Err(e) => {
                    // Stop, as the runtime does when no valid action comes.
                    tracing::error!("inference failed: {e}");
                    robots.iter().for_each(|&i| actions[i] = [0.0, 0.0]);
                }
            }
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
