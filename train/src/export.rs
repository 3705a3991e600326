//! Export of a trained policy as a model bundle (DESIGN.md's contract): `actor.onnx` and
//! `manifest.json` with checksums. MAPPO bundles have no consensus model.

use crate::TrainError;
use crate::checkpoint::Checkpoint;
use crate::eval::EvalReport;
use crate::mappo::task_config;
use hcswarm_bundle::onnx::{OPSET, actor_onnx};
use hcswarm_bundle::{
    ACTION_MEANING, ActionSpec, FORMAT_VERSION, Manifest, ObservationSpec, TrainingRecord,
    write_bundle,
};
use hcswarm_core::{OBSERVATION_LAYOUT_VERSION, observation_size};
use hcswarm_sim::BatchedEnv;
use std::collections::BTreeMap;
use std::path::Path;

/// Name and version the bundle is published under.
#[derive(Clone, Debug)]
pub struct BundleId {
    pub name: String,
    pub version: String,
}

impl BundleId {
    /// `ALGO-TASK-N`, version `1`.
    pub fn default_for(ckpt: &Checkpoint) -> Self {
        let c = &ckpt.config;
        Self {
            name: format!("{}-{}-{}", c.algo.name(), c.task, c.agents),
            version: "1".into(),
        }
    }
}

/// The manifest a checkpoint's bundle carries (checksums are filled in when written).
pub fn manifest(
    ckpt: &Checkpoint,
    id: &BundleId,
    evaluation: &[EvalReport],
) -> Result<Manifest, TrainError> {
    let c = &ckpt.config;
    let task = task_config(c);
    let obs_dim = observation_size(c.task);
    let sample = BatchedEnv::new(task.clone(), 1, c.seed)?.obs()[..obs_dim].to_vec();
    let hyperparameters: BTreeMap<String, serde_json::Value> = match serde_json::to_value(c) {
        Ok(serde_json::Value::Object(map)) => map.into_iter().collect(),
        _ => BTreeMap::new(),
    };
    Ok(Manifest {
        format: FORMAT_VERSION,
        name: id.name.clone(),
        version: id.version.clone(),
        task: c.task,
        observation: ObservationSpec {
            layout: OBSERVATION_LAYOUT_VERSION,
            size: obs_dim,
            encoder: task.encoder(),
        },
        action: ActionSpec {
            size: 2,
            meaning: ACTION_MEANING.into(),
            projection_distance_m: task.projection_distance_m,
        },
        history: 1,
        consensus: None,
        actors: 1,
        algorithm: c.algo.name().into(),
        hyperparameters,
        training: TrainingRecord {
            seed: c.seed,
            steps: ckpt.env_steps,
            evaluation: (!evaluation.is_empty())
                .then(|| serde_json::to_value(evaluation).expect("reports serialise")),
        },
        onnx_opset: OPSET,
        sample_observation: Some(sample),
        files: BTreeMap::new(),
    })
}

/// Writes the bundle of `ckpt` into `dir` (created; usually `ROOT/NAME/VERSION`).
pub fn export_bundle(
    ckpt: &Checkpoint,
    dir: &Path,
    id: &BundleId,
    evaluation: &[EvalReport],
) -> Result<Manifest, TrainError> {
    let manifest = manifest(ckpt, id, evaluation)?;
    let actor = actor_onnx(manifest.observation.size, None, &ckpt.actor_mlp());
    Ok(write_bundle(
        dir,
        manifest,
        &[("actor.onnx", actor.as_slice())],
    )?)
}
