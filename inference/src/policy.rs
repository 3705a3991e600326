//! A bundle as a team's policy: each robot's history kept by the policy server's rule and
//! each robot inferred on its own, so an evaluation is the stack's episode on any machine.

use crate::{BatchInput, Engine, EngineError};
use hcswarm_bundle::{Manifest, read_bundle};
use hcswarm_core::ObservationHistory;
use std::path::Path;

/// Why a bundle directory cannot be run.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// The directory is no valid bundle (manifest, files or checksums).
    #[error("reading bundle {dir}: {source}")]
    Read {
        dir: String,
        source: hcswarm_bundle::BundleError,
    },
    /// The bundle's models do not load or fail their trial inference.
    #[error("loading bundle {dir}: {source}")]
    Load { dir: String, source: EngineError },
}

/// A bundle run by the policy server's engine (tract), with the server's history rule, each
/// robot inferred on its own at batch 1 as the lock-step demo's server does
/// (`reproducible`): a batched plan's arithmetic can differ from it in the last bit, and
/// how often depends on the CPU's kernels, so only this makes an evaluation the stack's
/// episode on any machine.
pub struct BundlePolicy {
    engine: Engine,
    histories: Vec<ObservationHistory>,
    episode: u64,
    step: u64,
    obs: Vec<f32>,
    history: Vec<f32>,
}

impl BundlePolicy {
    /// Loads and checks the bundle in `dir`.
    pub fn load(dir: &Path) -> Result<Self, LoadError> {
        let name = dir.display().to_string();
        let files = read_bundle(dir).map_err(|source| LoadError::Read {
            dir: name.clone(),
            source,
        })?;
        let engine =
            Engine::load(&files, None).map_err(|source| LoadError::Load { dir: name, source })?;
        Ok(Self::new(engine))
    }

    /// The policy of a loaded engine.
    pub fn new(engine: Engine) -> Self {
        Self {
            engine,
            histories: Vec::new(),
            episode: 0,
            step: 0,
            obs: Vec::new(),
            history: Vec::new(),
        }
    }

    pub fn manifest(&self) -> &Manifest {
        self.engine.manifest()
    }

    /// The team size the bundle was trained with, when its manifest records it.
    pub fn trained_agents(&self) -> Option<usize> {
        self.manifest()
            .hyperparameters
            .get("agents")
            .and_then(|v| v.as_u64())
            .map(|v| v as usize)
    }

    /// Starts an episode of `n_agents` robots: empty histories.
    pub fn reset(&mut self, n_agents: usize) {
        self.histories = vec![ObservationHistory::new(); n_agents];
        self.episode += 1;
        self.step = 0;
    }

    /// One control step: `observations` is `[N, obs_dim]`, one action per robot goes into
    /// `actions`. A robot whose inference fails gets a stop (zero), as the runtime does
    /// when no valid action comes, and the error is returned after every robot was served.
    pub fn act(
        &mut self,
        observations: &[f32],
        actions: &mut [[f32; 2]],
    ) -> Result<(), EngineError> {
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
                &observations[i * d..(i + 1) * d],
                h,
            );
        }
        self.step += 1;
        // HAPPO bundles have one actor per agent index: robot i is inferred by actor i.
        let per_index = self.engine.actor_count() > 1;
        let mut failure = None;
        // One group of robots per actor: each robot alone, or the whole team.
        let size = if per_index { 1 } else { n.max(1) };
        for first in (0..n).step_by(size) {
            let robots = first..(first + size).min(n);
            self.obs.clear();
            self.history.clear();
            for i in robots.clone() {
                self.obs
                    .extend_from_slice(&observations[i * d..(i + 1) * d]);
                self.histories[i].extend_into(&mut self.history);
            }
            let batch = BatchInput {
                obs: &self.obs,
                history: &self.history,
                batch: robots.len(),
            };
            let actor = if per_index { robots.start } else { 0 };
            match self.engine.infer_each(actor, &batch) {
                Ok(out) => {
                    for (i, a) in robots.zip(out.actions) {
                        actions[i] = a;
                    }
                }
                Err(e) => {
                    robots.for_each(|i| actions[i] = [0.0, 0.0]);
                    failure = Some(e);
                }
            }
        }
        failure.map_or(Ok(()), Err)
    }
}
