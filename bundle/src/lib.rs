//! Model bundles: the contract between the trainer and the policy server.
//!
//! A bundle is a directory `NAME/VERSION/` holding `manifest.json`, an optional
//! `consensus.onnx`, and `actor.onnx` (or `actor_0.onnx` ... for one actor per agent index).
//!
//! - [`Manifest`]: what the bundle is (task, observation layout and size, history length,
//!   consensus size, algorithm, training record) and the SHA-256 of each file.
//! - [`write_bundle`], [`read_bundle`]: files on disk, checksums verified on read.
//! - [`onnx`]: ONNX graphs of hcswarm's networks (MLP actor, hierarchical consensus),
//!   written through tract-onnx's protobuf types, with reference forward passes.

mod files;
pub mod fixtures;
mod manifest;
pub mod onnx;

pub use files::{BundleError, BundleFiles, read_bundle, sha256_hex, write_bundle};
pub use manifest::{
    ACTION_MEANING, ActionSpec, ConsensusSpec, FORMAT_VERSION, Manifest, ManifestError,
    ObservationSpec, TrainingRecord,
};
