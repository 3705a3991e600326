//! Small, valid bundles with seeded weights, for tests, benchmarks and trying the policy
//! server before a trained model exists. They are untrained: their actions mean nothing.

use crate::files::{BundleError, write_bundle};
use crate::manifest::{
    ACTION_MEANING, ActionSpec, ConsensusSpec, FORMAT_VERSION, Manifest, ObservationSpec,
    TrainingRecord,
};
use crate::onnx::{Activation, ConsensusNet, Mlp, OPSET, actor_onnx, consensus_onnx};
use hcswarm_core::{
    Calibration, DEFAULT_PROJECTION_DISTANCE_M, EncoderConfig, OBSERVATION_LAYOUT_VERSION, Task,
    observation_size,
};
use std::collections::BTreeMap;
use std::path::Path;

/// What [`write_fixture_bundle`] builds.
#[derive(Clone, Debug)]
pub struct FixtureSpec {
    pub name: String,
    pub version: String,
    pub task: Task,
    /// Consensus shape, or none for a MAPPO-style bundle.
    pub consensus: Option<ConsensusSpec>,
    /// 1 for a shared actor, more for one actor per agent index.
    pub actors: usize,
    pub hidden: usize,
    pub seed: u64,
}

impl FixtureSpec {
    /// A bundle with a 3-layer consensus (K = 4, stride 2, C = 8) and one actor.
    pub fn hcmarl(name: &str, version: &str, task: Task, seed: u64) -> Self {
        Self {
            name: name.into(),
            version: version.into(),
            task,
            consensus: Some(ConsensusSpec {
                size: 8,
                layers: 3,
                classes: 4,
                stride: 2,
            }),
            actors: 1,
            hidden: 32,
            seed,
        }
    }

    /// A bundle without consensus and with one actor.
    pub fn mappo(name: &str, version: &str, task: Task, seed: u64) -> Self {
        Self {
            consensus: None,
            ..Self::hcmarl(name, version, task, seed)
        }
    }

    /// The networks of this fixture.
    pub fn networks(&self) -> (Option<ConsensusNet>, Vec<Mlp>) {
        let obs_dim = observation_size(self.task);
        let consensus = self
            .consensus
            .clone()
            .map(|spec| ConsensusNet::seeded(obs_dim, spec, 2, self.hidden, self.seed));
        let c = self.consensus.as_ref().map_or(0, |s| s.size);
        let actors = (0..self.actors)
            .map(|i| {
                Mlp::seeded(
                    &[obs_dim + c, self.hidden, self.hidden, 2],
                    Activation::Relu,
                    Some(Activation::Tanh),
                    self.seed * 31 + i as u64,
                )
            })
            .collect();
        (consensus, actors)
    }

    /// The manifest of this fixture (checksums are filled in when written).
    pub fn manifest(&self) -> Manifest {
        let obs_dim = observation_size(self.task);
        let history = self
            .consensus
            .as_ref()
            .map_or(1, |c| (c.layers - 1) * c.stride + 1);
        Manifest {
            format: FORMAT_VERSION,
            name: self.name.clone(),
            version: self.version.clone(),
            task: self.task,
            observation: ObservationSpec {
                layout: OBSERVATION_LAYOUT_VERSION,
                size: obs_dim,
                encoder: EncoderConfig::new(0.8, 1.0, &Calibration::E_PUCK2),
            },
            action: ActionSpec {
                size: 2,
                meaning: ACTION_MEANING.into(),
                projection_distance_m: DEFAULT_PROJECTION_DISTANCE_M,
            },
            history,
            consensus: self.consensus.clone(),
            actors: self.actors,
            algorithm: if self.consensus.is_some() {
                "hcmarl"
            } else {
                "mappo"
            }
            .into(),
            hyperparameters: BTreeMap::new(),
            training: TrainingRecord {
                seed: self.seed,
                steps: 0,
                evaluation: None,
            },
            onnx_opset: OPSET,
            sample_observation: Some(
                (0..obs_dim)
                    .map(|i| ((i * 37 % 17) as f32 / 8.5) - 1.0)
                    .collect(),
            ),
            files: BTreeMap::new(),
        }
    }

    /// The bundle's files, name and bytes.
    pub fn files(&self) -> Vec<(String, Vec<u8>)> {
        let obs_dim = observation_size(self.task);
        let (consensus, actors) = self.networks();
        let mut files = Vec::new();
        if let Some(net) = &consensus {
            files.push(("consensus.onnx".to_owned(), consensus_onnx(net)));
        }
        let c = self.consensus.as_ref().map(|s| s.size);
        let names = self.manifest().actor_files();
        for (name, mlp) in names.into_iter().zip(&actors) {
            files.push((name, actor_onnx(obs_dim, c, mlp)));
        }
        files
    }
}

/// Writes the fixture bundle into `dir` (usually `ROOT/NAME/VERSION`).
pub fn write_fixture_bundle(dir: &Path, spec: &FixtureSpec) -> Result<Manifest, BundleError> {
    let files = spec.files();
    let refs: Vec<(&str, &[u8])> = files
        .iter()
        .map(|(n, b)| (n.as_str(), b.as_slice()))
        .collect();
    write_bundle(dir, spec.manifest(), &refs)
}
