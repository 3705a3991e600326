//! Exported graphs run by tract give the reference forward passes' outputs, and bundles
//! round-trip through the disk with their checksums verified.

use hcswarm_bundle::fixtures::{FixtureSpec, write_fixture_bundle};
use hcswarm_bundle::onnx::{actor_onnx, consensus_onnx};
use hcswarm_bundle::{BundleError, read_bundle};
use hcswarm_core::Task;
use tract_onnx::prelude::*;

fn plan(bytes: &[u8]) -> std::sync::Arc<TypedRunnableModel> {
    tract_onnx::onnx()
        .model_for_read(&mut &bytes[..])
        .unwrap()
        .into_optimized()
        .unwrap()
        .into_runnable()
        .unwrap()
}

fn inputs(batch: usize, width: usize, seed: usize) -> Vec<f32> {
    (0..batch * width)
        .map(|i| (((i * 7919 + seed * 104729) % 2001) as f32 / 1000.0) - 1.0)
        .collect()
}

#[test]
fn actor_matches_reference_forward() {
    let spec = FixtureSpec::hcmarl("a", "1", Task::Navigation, 3);
    let (_, actors) = spec.networks();
    let mlp = &actors[0];
    let obs_dim = hcswarm_core::observation_size(Task::Navigation);
    let c = 8;
    let model = plan(&actor_onnx(obs_dim, Some(c), mlp));
    for batch in [1, 5, 64] {
        let obs = inputs(batch, obs_dim, 1);
        let cons = inputs(batch, c, 2);
        let out = model
            .run(tvec![
                Tensor::from_shape(&[batch, obs_dim], &obs).unwrap().into(),
                Tensor::from_shape(&[batch, c], &cons).unwrap().into(),
            ])
            .unwrap();
        let action = out[0].to_plain_array_view::<f32>().unwrap();
        assert_eq!(action.shape(), &[batch, 2]);
        for b in 0..batch {
            let mut x = obs[b * obs_dim..(b + 1) * obs_dim].to_vec();
            x.extend_from_slice(&cons[b * c..(b + 1) * c]);
            let expected = mlp.forward(&x);
            for j in 0..2 {
                let got = action[[b, j]];
                assert!(
                    (got - expected[j]).abs() <= 1e-5,
                    "batch {batch} row {b}: {got} vs {}",
                    expected[j]
                );
                assert!((-1.0..=1.0).contains(&got));
            }
        }
    }
}

#[test]
fn consensus_matches_reference_forward() {
    let spec = FixtureSpec::hcmarl("c", "1", Task::Rendezvous, 9);
    let (net, _) = spec.networks();
    let net = net.unwrap();
    let (h, d) = (net.history(), net.obs_dim);
    assert_eq!(h, 5);
    let model = plan(&consensus_onnx(&net));
    let batch = 16;
    let hist = inputs(batch, h * d, 4);
    let out = model
        .run(tvec![
            Tensor::from_shape(&[batch, h, d], &hist).unwrap().into()
        ])
        .unwrap();
    let consensus = out[0].to_plain_array_view::<f32>().unwrap();
    let classes = out[1].to_plain_array_view::<i64>().unwrap();
    assert_eq!(consensus.shape(), &[batch, 8]);
    assert_eq!(classes.shape(), &[batch, 3]);
    let mut seen = std::collections::BTreeSet::new();
    for b in 0..batch {
        let (expected, expected_classes) = net.forward(&hist[b * h * d..(b + 1) * h * d]);
        for j in 0..8 {
            assert!(
                (consensus[[b, j]] - expected[j]).abs() <= 1e-5,
                "row {b} value {j}"
            );
        }
        for m in 0..3 {
            assert_eq!(classes[[b, m]], expected_classes[m]);
            seen.insert(expected_classes[m]);
        }
    }
    assert!(seen.len() > 1, "inputs should not all fall in one class");
}

#[test]
fn bundle_round_trips_and_detects_tampering() {
    let dir = tempfile::tempdir().unwrap();
    let spec = FixtureSpec::hcmarl("nav", "7", Task::Navigation, 1);
    let path = dir.path().join("nav/7");
    let written = write_fixture_bundle(&path, &spec).unwrap();
    let read = read_bundle(&path).unwrap();
    assert_eq!(read.manifest, written);
    assert_eq!(read.files.len(), 2);
    assert!(read.file("consensus.onnx").is_some() && read.file("actor.onnx").is_some());

    let mut actor = std::fs::read(path.join("actor.onnx")).unwrap();
    actor[100] ^= 0xff;
    std::fs::write(path.join("actor.onnx"), &actor).unwrap();
    assert!(matches!(
        read_bundle(&path),
        Err(BundleError::Checksum { .. })
    ));
    std::fs::remove_file(path.join("actor.onnx")).unwrap();
    assert!(matches!(read_bundle(&path), Err(BundleError::MissingFile(f)) if f == "actor.onnx"));
}

#[test]
fn manifest_validation_names_the_problem() {
    let mut m = FixtureSpec::mappo("m", "1", Task::Rendezvous, 1).manifest();
    m.files.insert("actor.onnx".into(), "00".into());
    m.validate().unwrap();
    let mut wrong = m.clone();
    wrong.observation.layout = 99;
    assert!(
        wrong
            .validate()
            .unwrap_err()
            .to_string()
            .contains("layout 99")
    );
    let mut wrong = m.clone();
    wrong.observation.size = 10;
    assert!(
        wrong
            .validate()
            .unwrap_err()
            .to_string()
            .contains("size 10")
    );
    let mut wrong = m.clone();
    wrong.history = 3;
    assert!(wrong.validate().is_err());
    let mut wrong = m.clone();
    wrong.name = "../etc".into();
    assert!(wrong.validate().is_err());
    let mut wrong = m;
    wrong.files.clear();
    assert!(
        wrong
            .validate()
            .unwrap_err()
            .to_string()
            .contains("actor.onnx")
    );
}
