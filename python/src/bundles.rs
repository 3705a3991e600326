//! Bundles from Python: an import of ONNX graphs (`hcswarm.import_bundle`) and tract's
//! answer to given inputs (`hcswarm._hcswarm.infer`, for parity checks against another
//! runtime).

use hcswarm_core::Task;
use hcswarm_inference::import::{ImportSpec, import_bundle as import};
use hcswarm_inference::{BatchInput, Engine};
use hcswarm_sim::TaskConfig;
use numpy::ndarray::{Array2, ArrayView2, ArrayView3};
use numpy::{IntoPyArray, PyArray2, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;

fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// Imports an actor (and, for HC-MARL, a consensus model) exported to ONNX into a bundle in
/// `out`: interface, opset and operators checked, a trial inference by tract, manifest and
/// checksums written. Returns the manifest as a dict; a refusal is a ValueError saying
/// what to change in the export.
#[pyfunction]
#[pyo3(signature = (actor, out, task, name, version = "1", consensus = None, agents = None, classes = 4, stride = None))]
#[allow(clippy::too_many_arguments)]
pub fn import_bundle<'py>(
    py: Python<'py>,
    actor: PathBuf,
    out: PathBuf,
    task: &str,
    name: &str,
    version: &str,
    consensus: Option<PathBuf>,
    agents: Option<usize>,
    classes: usize,
    stride: Option<usize>,
) -> PyResult<Bound<'py, PyAny>> {
    let task: Task = task.parse().map_err(value_error)?;
    let spec = ImportSpec {
        task,
        name: name.to_owned(),
        version: version.to_owned(),
        actor,
        consensus,
        classes,
        stride,
        agents,
        encoder: TaskConfig::new(task, agents.unwrap_or(3)).encoder(),
        sample_observation: None,
    };
    let imported = py.detach(|| import(&spec, &out)).map_err(value_error)?;
    let json = serde_json::to_string(&imported.manifest).map_err(value_error)?;
    py.import("json")?.call_method1("loads", (json,))
}

/// The bundle in `dir` run by tract on `obs` `(batch, obs_dim)` (and, with a consensus,
/// `history` `(batch, H, obs_dim)`, row 0 newest): `{"action": (batch, 2)}` and, with a
/// consensus, `"classes"` `(batch, layers)`.
#[pyfunction]
#[pyo3(signature = (dir, obs, history = None))]
pub fn infer<'py>(
    py: Python<'py>,
    dir: PathBuf,
    obs: PyReadonlyArray2<'py, f32>,
    history: Option<PyReadonlyArray3<'py, f32>>,
) -> PyResult<Bound<'py, PyDict>> {
    let files = hcswarm_bundle::read_bundle(&dir).map_err(value_error)?;
    let engine = Engine::load(&files, None).map_err(value_error)?;
    let m = engine.manifest();
    let obs: ArrayView2<'_, f32> = obs.as_array();
    let batch = obs.nrows();
    if obs.ncols() != m.observation.size {
        return Err(PyValueError::new_err(format!(
            "obs must have {} columns for {}, got {}",
            m.observation.size,
            m.task,
            obs.ncols()
        )));
    }
    let obs: Vec<f32> = obs.iter().copied().collect();
    let history: Vec<f32> = match (&m.consensus, history) {
        (Some(_), Some(h)) => {
            let h: ArrayView3<'_, f32> = h.as_array();
            if h.shape() != [batch, m.history, m.observation.size] {
                return Err(PyValueError::new_err(format!(
                    "history must have shape {:?}, got {:?}",
                    [batch, m.history, m.observation.size],
                    h.shape()
                )));
            }
            h.iter().copied().collect()
        }
        (Some(_), None) => {
            return Err(PyValueError::new_err(
                "this bundle has a consensus: pass history",
            ));
        }
        (None, _) => Vec::new(),
    };
    let out = engine
        .infer_each(
            0,
            &BatchInput {
                obs: &obs,
                history: &history,
                batch,
            },
        )
        .map_err(value_error)?;
    let dict = PyDict::new(py);
    let actions = Array2::from_shape_fn((batch, 2), |(i, k)| out.actions[i][k]);
    dict.set_item("action", actions.into_pyarray(py))?;
    if !out.classes.is_empty() {
        let layers = out.classes[0].len();
        let classes = Array2::from_shape_fn((batch, layers), |(i, l)| i64::from(out.classes[i][l]));
        let classes: Bound<'py, PyArray2<i64>> = classes.into_pyarray(py);
        dict.set_item("classes", classes)?;
    }
    Ok(dict)
}
