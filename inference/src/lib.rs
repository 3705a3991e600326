//! hcswarm's inference: model bundles run by tract, in one place for the policy server,
//! evaluation and the experiments.
//!
//! - [`Engine`]: a loaded bundle, its consensus and actor models checked against the bundle
//!   contract (inputs, outputs, shapes) and by a trial inference, run on a batch.
//! - [`BundlePolicy`]: a bundle acting for a whole team, each robot's history kept by the
//!   policy server's rule (`hcswarm_core::ObservationHistory`).
//! - [`import::import_bundle`]: ONNX graphs exported elsewhere (PyTorch) into a bundle.
//!
//! ```
//! use hcswarm_bundle::fixtures::{FixtureSpec, write_fixture_bundle};
//! use hcswarm_core::{Task, observation_size};
//! use hcswarm_inference::BundlePolicy;
//!
//! let dir = std::env::temp_dir().join(format!("hcswarm-inference-doc-{}", std::process::id()));
//! let spec = FixtureSpec::hcmarl("doc", "1", Task::Rendezvous, 1);
//! write_fixture_bundle(&dir, &spec).unwrap();
//! let mut policy = BundlePolicy::load(&dir).unwrap();
//! let observations = vec![0.0; 3 * observation_size(Task::Rendezvous)];
//! let mut actions = [[0.0; 2]; 3];
//! policy.act(&observations, &mut actions).unwrap();
//! assert!(actions.iter().flatten().all(|a| (-1.0..=1.0).contains(a)));
//! std::fs::remove_dir_all(&dir).unwrap();
//! ```
//!
//! Architecture invariant: inference does no I/O beyond reading a bundle and knows nothing
//! of Zenoh, HTTP or the simulator.

mod engine;
pub mod import;
mod policy;

pub use engine::{BatchInput, BatchOutput, Engine, EngineError, MAX_BATCH};
pub use policy::{BundlePolicy, LoadError};
