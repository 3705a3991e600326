//! ONNX graphs exported elsewhere (PyTorch's `torch.onnx.export`) into a validated bundle.
//!
//! [`import_bundle`] checks each graph against the bundle contract before tract sees it, so
//! a refusal says what to change in the export (the input and output names, a dimension
//! that is dynamic or fixed where it must not be, the opset, an operator tract does not
//! run), then loads the bundle as the policy server would (`Engine::load`: tract plans at a
//! symbolic batch and at batch 1, a trial inference on zeros and on a sample
//! observation), and writes the manifest and the files with their checksums.

use crate::engine::{DeclaredShape, declared};
use crate::{Engine, EngineError};
use hcswarm_bundle::{
    ACTION_MEANING, ActionSpec, BundleFiles, ConsensusSpec, FORMAT_VERSION, Manifest,
    ObservationSpec, TrainingRecord, read_bundle, write_bundle,
};
use hcswarm_core::{
    DEFAULT_PROJECTION_DISTANCE_M, EncoderConfig, OBSERVATION_LAYOUT_VERSION, Task,
    observation_size,
};
use prost::Message;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use tract_onnx::pb::ModelProto;

/// The oldest and newest ONNX opsets an import takes (what tract-onnx 0.23 reads and the
/// bundled models use; `torch.onnx.export(..., opset_version=17)` is a safe choice).
pub const OPSETS: std::ops::RangeInclusive<i64> = 9..=22;

/// What to import.
#[derive(Clone, Debug)]
pub struct ImportSpec {
    pub task: Task,
    /// Bundle name and version (key chunks: letters, digits, `-`, `_`, `.`).
    pub name: String,
    pub version: String,
    /// The actor: inputs `obs` `[batch, obs_dim]` (and `consensus` `[batch, C]` with a
    /// consensus model), output `action` `[batch, 2]` in [-1, 1].
    pub actor: PathBuf,
    /// A consensus model (HC-MARL): input `obs_history` `[batch, H, obs_dim]`, outputs
    /// `consensus` `[batch, C]` and `classes` `[batch, layers]` (int64).
    pub consensus: Option<PathBuf>,
    /// Classes per layer, recorded in the manifest (the model holds them itself).
    pub classes: usize,
    /// Steps between a layer's observations, recorded in the manifest; by default the one
    /// the graph's history implies (`H = (layers - 1) stride + 1`).
    pub stride: Option<usize>,
    /// The team size it was trained for, recorded as the `agents` hyper-parameter.
    pub agents: Option<usize>,
    /// The encoder's scales the policy was trained with (`TaskConfig::encoder` of its task
    /// and team size), recorded in the manifest.
    pub encoder: EncoderConfig,
    /// A real observation for the trial inference (by default the encoder's zeros only).
    pub sample_observation: Option<Vec<f32>>,
}

/// Why an import was refused; each says what to change.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    #[error("reading {path}: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file} is not an ONNX model: {message}")]
    NotOnnx { file: String, message: String },
    #[error("{file}: {message}")]
    Export { file: String, message: String },
    #[error("the models load but fail the bundle's checks: {0}")]
    Engine(#[from] EngineError),
    #[error("writing the bundle: {0}")]
    Bundle(#[from] hcswarm_bundle::BundleError),
}

/// An imported bundle: its manifest and where it was written.
#[derive(Clone, Debug)]
pub struct Imported {
    pub manifest: Manifest,
    pub dir: PathBuf,
}

fn export_error(file: &str, message: String) -> ImportError {
    ImportError::Export {
        file: file.to_owned(),
        message,
    }
}

fn read(path: &Path) -> Result<Vec<u8>, ImportError> {
    std::fs::read(path).map_err(|source| ImportError::Read {
        path: path.display().to_string(),
        source,
    })
}

/// The model's opset (the default domain's), refused outside [`OPSETS`].
fn opset(file: &str, model: &ModelProto) -> Result<i64, ImportError> {
    let version = model
        .opset_import
        .iter()
        .find(|o| o.domain.is_empty() || o.domain == "ai.onnx")
        .map(|o| o.version)
        .ok_or_else(|| export_error(file, "the model names no ONNX opset".into()))?;
    if !OPSETS.contains(&version) {
        return Err(export_error(
            file,
            format!(
                "opset {version} is outside what tract runs ({}-{}): export with opset_version=17",
                OPSETS.start(),
                OPSETS.end()
            ),
        ));
    }
    Ok(version)
}

/// Every operator of the graph tract runs; the ones it does not, named.
fn operators(file: &str, model: &ModelProto) -> Result<(), ImportError> {
    let known = tract_onnx::onnx().op_register.0;
    let mut missing: Vec<&str> = model
        .graph
        .iter()
        .flat_map(|g| &g.node)
        .filter(|n| n.domain.is_empty() || n.domain == "ai.onnx")
        .map(|n| n.op_type.as_str())
        .filter(|op| !known.contains_key(*op))
        .collect();
    missing.sort_unstable();
    missing.dedup();
    if missing.is_empty() {
        return Ok(());
    }
    Err(export_error(
        file,
        format!(
            "tract does not run the operators {missing:?}: replace the layers that produce them (or export with another opset)"
        ),
    ))
}

/// `found` against the contract's `(name, dims)`: `None` is the batch, which must be
/// dynamic; every other dimension must be fixed at the given size.
fn interface(
    file: &str,
    what: &str,
    found: &[(String, i32, DeclaredShape)],
    want: &[(&str, Vec<Option<i64>>)],
    hint: &str,
) -> Result<(), ImportError> {
    let names: Vec<&str> = found.iter().map(|f| f.0.as_str()).collect();
    let wanted: Vec<&str> = want.iter().map(|w| w.0).collect();
    if names != wanted {
        return Err(export_error(
            file,
            format!(
                "its {what} are named {names:?}; the bundle contract needs {wanted:?} ({hint})"
            ),
        ));
    }
    for ((name, _, shape), (_, dims)) in found.iter().zip(want) {
        if shape.len() != dims.len() {
            return Err(export_error(
                file,
                format!(
                    "{name} has {} dimensions, the contract needs {} ({dims:?})",
                    shape.len(),
                    dims.len()
                ),
            ));
        }
        for (axis, (got, want)) in shape.iter().zip(dims).enumerate() {
            match (got, want) {
                (Some(fixed), None) => {
                    return Err(export_error(
                        file,
                        format!(
                            "{name}'s batch dimension is fixed at {fixed}: export with dynamic_axes={{'{name}': {{0: 'batch'}}}}"
                        ),
                    ));
                }
                (None, Some(n)) => {
                    return Err(export_error(
                        file,
                        format!(
                            "{name}'s dimension {axis} is dynamic; it must be fixed at {n}: leave it out of dynamic_axes"
                        ),
                    ));
                }
                (Some(g), Some(n)) if g != n => {
                    return Err(export_error(
                        file,
                        format!("{name}'s dimension {axis} is {g}; the task needs {n}"),
                    ));
                }
                _ => {}
            }
        }
    }
    Ok(())
}

/// Imports `spec` into `dir` (usually `ROOT/NAME/VERSION`): checks, trial inference, manifest,
/// checksums.
pub fn import_bundle(spec: &ImportSpec, dir: &Path) -> Result<Imported, ImportError> {
    let obs = observation_size(spec.task) as i64;
    let actor_bytes = read(&spec.actor)?;
    let parse = |file: &str, bytes: &[u8]| {
        ModelProto::decode(bytes).map_err(|e| ImportError::NotOnnx {
            file: file.to_owned(),
            message: e.to_string(),
        })
    };
    let actor = parse("actor.onnx", &actor_bytes)?;
    let opset_version = opset("actor.onnx", &actor)?;
    operators("actor.onnx", &actor)?;
    let mut consensus_spec = None;
    let mut history = 1;
    let mut files: Vec<(String, Vec<u8>)> = Vec::new();
    if let Some(path) = &spec.consensus {
        let bytes = read(path)?;
        let model = parse("consensus.onnx", &bytes)?;
        opset("consensus.onnx", &model)?;
        operators("consensus.onnx", &model)?;
        let inputs = declared(&model, false);
        let outputs = declared(&model, true);
        // H and C and the layer count come from the graph itself.
        let dim = |v: &[(String, i32, DeclaredShape)], i: usize, axis: usize| {
            v.get(i)
                .and_then(|(_, _, s)| s.get(axis).copied().flatten())
        };
        let h = dim(&inputs, 0, 1).ok_or_else(|| {
            export_error(
                "consensus.onnx",
                "obs_history's history dimension must be fixed (leave it out of dynamic_axes)"
                    .into(),
            )
        })?;
        let c = dim(&outputs, 0, 1).unwrap_or(0);
        let layers = dim(&outputs, 1, 1).unwrap_or(0);
        interface(
            "consensus.onnx",
            "inputs",
            &inputs,
            &[("obs_history", vec![None, Some(h), Some(obs)])],
            "torch.onnx.export(..., input_names=['obs_history'])",
        )?;
        interface(
            "consensus.onnx",
            "outputs",
            &outputs,
            &[
                ("consensus", vec![None, Some(c)]),
                ("classes", vec![None, Some(layers)]),
            ],
            "output_names=['consensus', 'classes']",
        )?;
        history = h as usize;
        let layers = layers as usize;
        let stride = spec.stride.unwrap_or(if layers > 1 {
            (history - 1) / (layers - 1)
        } else {
            1
        });
        consensus_spec = Some(ConsensusSpec {
            size: c as usize,
            layers,
            classes: spec.classes,
            stride,
        });
        files.push(("consensus.onnx".into(), bytes));
    }
    let mut actor_inputs = vec![("obs", vec![None, Some(obs)])];
    if let Some(c) = &consensus_spec {
        actor_inputs.push(("consensus", vec![None, Some(c.size as i64)]));
    }
    let hint = if consensus_spec.is_some() {
        "torch.onnx.export(..., input_names=['obs', 'consensus'])"
    } else {
        "torch.onnx.export(..., input_names=['obs'])"
    };
    interface(
        "actor.onnx",
        "inputs",
        &declared(&actor, false),
        &actor_inputs,
        hint,
    )?;
    interface(
        "actor.onnx",
        "outputs",
        &declared(&actor, true),
        &[("action", vec![None, Some(2)])],
        "output_names=['action']",
    )?;
    files.push(("actor.onnx".into(), actor_bytes));

    let mut hyperparameters = BTreeMap::new();
    hyperparameters.insert("source".to_owned(), serde_json::json!("onnx import"));
    if let Some(agents) = spec.agents {
        hyperparameters.insert("agents".to_owned(), serde_json::json!(agents));
    }
    let manifest = Manifest {
        format: FORMAT_VERSION,
        name: spec.name.clone(),
        version: spec.version.clone(),
        task: spec.task,
        observation: ObservationSpec {
            layout: OBSERVATION_LAYOUT_VERSION,
            size: obs as usize,
            encoder: spec.encoder,
        },
        action: ActionSpec {
            size: 2,
            meaning: ACTION_MEANING.to_owned(),
            projection_distance_m: DEFAULT_PROJECTION_DISTANCE_M,
        },
        history,
        algorithm: if consensus_spec.is_some() {
            "hcmarl"
        } else {
            "mappo"
        }
        .to_owned(),
        consensus: consensus_spec,
        actors: 1,
        hyperparameters,
        training: TrainingRecord::default(),
        onnx_opset: opset_version,
        sample_observation: spec.sample_observation.clone(),
        files: BTreeMap::new(),
    };
    // Loaded as the policy server will before anything is written.
    let loaded = BundleFiles {
        manifest: manifest.clone(),
        files: files.iter().cloned().collect(),
    };
    Engine::load(&loaded, None)?;
    let refs: Vec<(&str, &[u8])> = files
        .iter()
        .map(|(n, b)| (n.as_str(), b.as_slice()))
        .collect();
    let manifest = write_bundle(dir, manifest, &refs)?;
    // What was written reads back whole.
    read_bundle(dir)?;
    Ok(Imported {
        manifest,
        dir: dir.to_owned(),
    })
}
