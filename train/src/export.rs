//! Export of a trained policy as a model bundle (docs/contracts.md, "Model bundle"): `manifest.json` with
//! checksums, `actor.onnx` (MAPPO, HC-MARL) or `actor_<i>.onnx` per agent index (HAPPO), and
//! for HC-MARL `consensus.onnx`, whose output the actor reads beside the observation.

use crate::TrainError;
use crate::checkpoint::Checkpoint;
use crate::config::task_config;
use hcswarm_bundle::onnx::{OPSET, actor_onnx, consensus_onnx};
use hcswarm_bundle::{
    ACTION_MEANING, ActionSpec, FORMAT_VERSION, Manifest, ObservationSpec, TrainingRecord,
    write_bundle,
};
use hcswarm_core::{OBSERVATION_LAYOUT_VERSION, observation_size};
use hcswarm_sim::BatchedEnv;
use hcswarm_sim::EvalReport;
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
        history: if ckpt.consensus.is_some() {
            c.consensus.history()
        } else {
            1
        },
        consensus: ckpt.consensus_net().map(|net| net.spec),
        actors: c.actor_count(),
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
    let obs_dim = manifest.observation.size;
    let consensus_size = manifest.consensus.as_ref().map(|c| c.size);
    let mut files: Vec<(String, Vec<u8>)> = Vec::new();
    if let Some(net) = ckpt.consensus_net() {
        files.push(("consensus.onnx".into(), consensus_onnx(&net)));
    }
    for (name, (mean, _)) in manifest.actor_files().into_iter().zip(ckpt.actor_parts()) {
        files.push((name, actor_onnx(obs_dim, consensus_size, &mean)));
    }
    let refs: Vec<(&str, &[u8])> = files
        .iter()
        .map(|(n, b)| (n.as_str(), b.as_slice()))
        .collect();
    Ok(write_bundle(dir, manifest, &refs)?)
}
