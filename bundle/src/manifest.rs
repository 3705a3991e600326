//! `manifest.json`: the description of a bundle.

use hcswarm_core::{
    EncoderConfig, OBSERVATION_LAYOUT_VERSION, Task, check_chunk, observation_size,
};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Version of the manifest format in this module.
pub const FORMAT_VERSION: u32 = 1;

/// What the two action values mean, recorded in every manifest.
pub const ACTION_MEANING: &str = "desired body-frame velocity [ux, uy] of the point projection_distance_m ahead of the axle, as a fraction of the top speed, in [-1, 1]";

/// The observation a bundle expects.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObservationSpec {
    /// Observation layout version ([`OBSERVATION_LAYOUT_VERSION`]).
    pub layout: u32,
    /// Values per observation.
    pub size: usize,
    /// Scales the encoder used in training.
    pub encoder: EncoderConfig,
}

/// The action a bundle produces.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionSpec {
    /// Values per action (2).
    pub size: usize,
    /// Human-readable meaning ([`ACTION_MEANING`]).
    pub meaning: String,
    /// Distance of the controlled point ahead of the axle, metres.
    pub projection_distance_m: f32,
}

/// Shape of the consensus model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConsensusSpec {
    /// Values of the consensus vector fed to the actor (`C`).
    pub size: usize,
    /// Hierarchy layers (`M`); layer m reads m observations `stride` apart.
    pub layers: usize,
    /// Classes per layer (`K`).
    pub classes: usize,
    /// Steps between the observations a layer reads (`s`).
    pub stride: usize,
}

/// How the bundle was made.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainingRecord {
    pub seed: u64,
    /// Environment steps of training.
    pub steps: u64,
    /// Evaluation figures, as the trainer reported them.
    #[serde(default)]
    pub evaluation: Option<serde_json::Value>,
}

/// The manifest of a bundle.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Manifest format ([`FORMAT_VERSION`]).
    pub format: u32,
    pub name: String,
    pub version: String,
    pub task: Task,
    pub observation: ObservationSpec,
    pub action: ActionSpec,
    /// Rows of past observations the consensus model reads (`H`; 1 without consensus).
    pub history: usize,
    /// Present when the bundle has `consensus.onnx`.
    pub consensus: Option<ConsensusSpec>,
    /// Number of actor models: 1 (shared parameters) or one per agent index (HAPPO).
    pub actors: usize,
    /// `mappo`, `happo` or `hcmarl`.
    pub algorithm: String,
    #[serde(default)]
    pub hyperparameters: BTreeMap<String, serde_json::Value>,
    #[serde(default)]
    pub training: TrainingRecord,
    /// ONNX opset the models use.
    pub onnx_opset: i64,
    /// An observation recorded in training, for the server's trial inference.
    #[serde(default)]
    pub sample_observation: Option<Vec<f32>>,
    /// SHA-256 (lower-case hex) of every file of the bundle but the manifest.
    pub files: BTreeMap<String, String>,
}

/// A manifest that contradicts itself or this build's contracts.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ManifestError {
    #[error("manifest format {0} is not supported (this build reads format {FORMAT_VERSION})")]
    Format(u32),
    #[error("invalid bundle name or version: {0}")]
    Name(String),
    #[error(
        "observation layout {got} does not match this build's layout {OBSERVATION_LAYOUT_VERSION}"
    )]
    Layout { got: u32 },
    #[error("observation size {got} does not match task {task}'s {expected}")]
    ObservationSize {
        task: Task,
        expected: usize,
        got: usize,
    },
    #[error("action size must be 2, got {0}")]
    ActionSize(usize),
    #[error("{0}")]
    Inconsistent(String),
}

impl Manifest {
    /// File names the manifest's shape requires.
    pub fn required_files(&self) -> Vec<String> {
        let mut files = Vec::new();
        if self.consensus.is_some() {
            files.push("consensus.onnx".to_owned());
        }
        files.extend(self.actor_files());
        files
    }

    /// Actor file names, in agent-index order.
    pub fn actor_files(&self) -> Vec<String> {
        if self.actors == 1 {
            vec!["actor.onnx".to_owned()]
        } else {
            (0..self.actors)
                .map(|i| format!("actor_{i}.onnx"))
                .collect()
        }
    }

    /// Checks the manifest against itself and this build's observation layout.
    pub fn validate(&self) -> Result<(), ManifestError> {
        if self.format != FORMAT_VERSION {
            return Err(ManifestError::Format(self.format));
        }
        check_chunk("bundle name", &self.name).map_err(|e| ManifestError::Name(e.to_string()))?;
        check_chunk("bundle version", &self.version)
            .map_err(|e| ManifestError::Name(e.to_string()))?;
        if self.observation.layout != OBSERVATION_LAYOUT_VERSION {
            return Err(ManifestError::Layout {
                got: self.observation.layout,
            });
        }
        let expected = observation_size(self.task);
        if self.observation.size != expected {
            return Err(ManifestError::ObservationSize {
                task: self.task,
                expected,
                got: self.observation.size,
            });
        }
        if self.action.size != 2 {
            return Err(ManifestError::ActionSize(self.action.size));
        }
        let bad = |m: String| Err(ManifestError::Inconsistent(m));
        if self.actors == 0 {
            return bad("actors must be at least 1".into());
        }
        match &self.consensus {
            None if self.history != 1 => {
                return bad("history must be 1 without a consensus model".into());
            }
            Some(c) => {
                if c.layers == 0 || c.size == 0 || c.classes == 0 || c.stride == 0 {
                    return bad(
                        "consensus layers, size, classes and stride must be at least 1".into(),
                    );
                }
                let needed = (c.layers - 1) * c.stride + 1;
                if self.history != needed {
                    return bad(format!(
                        "history {} does not fit {} layers of stride {} (needs {needed})",
                        self.history, c.layers, c.stride
                    ));
                }
            }
            None => {}
        }
        if let Some(sample) = &self.sample_observation
            && sample.len() != self.observation.size
        {
            return bad(format!(
                "sample_observation has {} values, the observation {}",
                sample.len(),
                self.observation.size
            ));
        }
        for f in self.required_files() {
            if !self.files.contains_key(&f) {
                return bad(format!("files lists no checksum for {f}"));
            }
        }
        for f in self.files.keys() {
            check_chunk("bundle file", f)
                .map_err(|e| ManifestError::Inconsistent(e.to_string()))?;
            if f == "manifest.json" {
                return bad("the manifest cannot list itself".into());
            }
        }
        Ok(())
    }
}
