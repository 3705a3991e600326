//! `hcswarm._hcswarm`: the native half of the `hcswarm` Python package.
//!
//! - `batched::Batched` (`hcswarm.BatchedEnv` in Python): B environments of N robots stepped
//!   together over numpy arrays, the step running on the simulator's own threads with the
//!   GIL released, optionally through each robot's safety filter.
//! - `import_bundle`: ONNX graphs exported from PyTorch into a validated bundle
//!   (`hcswarm_inference::import`).
//! - `infer`: a bundle run by tract on given inputs, for parity checks.
//!
//! The PettingZoo environment is plain Python over `batched::Batched` (`python/hcswarm/`).

mod batched;
mod bundles;

use pyo3::prelude::*;

/// The module Python imports as `hcswarm._hcswarm`.
#[pymodule]
fn _hcswarm(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<batched::Batched>()?;
    m.add_function(wrap_pyfunction!(bundles::import_bundle, m)?)?;
    m.add_function(wrap_pyfunction!(bundles::infer, m)?)?;
    m.add_function(wrap_pyfunction!(batched::observation_size, m)?)?;
    Ok(())
}
