//! Every input of the committed fuzz corpora (`fuzz/corpus/<target>/`), and every crash the
//! fuzzer found (`fuzz/regressions/<target>/`), through the fuzz targets' bodies on the
//! stable toolchain: what the fuzzer found stays tested. The fuzzer itself runs with
//! `cargo +nightly fuzz run <target>` (docs/runtime.md, "Fuzzing").

use hcswarm_tests::fuzz::TARGETS;
use std::path::Path;

#[test]
fn every_corpus_input_is_handled_without_a_panic() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz");
    let mut total = 0;
    for (target, body) in TARGETS {
        let mut inputs = 0;
        for dir in ["corpus", "regressions"] {
            let Ok(entries) = std::fs::read_dir(root.join(dir).join(target)) else {
                continue;
            };
            for entry in entries {
                let path = entry.unwrap().path();
                let data = std::fs::read(&path).unwrap();
                let outcome = std::panic::catch_unwind(|| body(&data));
                assert!(outcome.is_ok(), "{target}: {} panicked", path.display());
                inputs += 1;
            }
        }
        assert!(
            inputs > 0,
            "{target} has no corpus under {}",
            root.display()
        );
        total += inputs;
    }
    println!("{total} corpus inputs");
}

/// Writes the seed inputs the fuzzers start from (`cargo test -p hcswarm-tests --test e2e
/// -- --ignored write_fuzz_seeds`): one encoded message of every wire type, a robot byte
/// stream with every packet kind, the bundled models' manifests and an actor model.
#[test]
#[ignore = "writes fuzz/corpus seeds; run by hand when the formats change"]
fn write_fuzz_seeds() {
    use hcswarm_adapters::epuck::protocol::{
        Command, EMPTY_ID, IMAGE_ID, IMAGE_SIZE, SENSORS_ID, SensorPacket,
    };
    use hcswarm_core::*;
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/corpus");
    let write = |target: &str, name: &str, bytes: &[u8]| {
        let dir = root.join(target);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(format!("seed-{name}")), bytes).unwrap();
    };
    let w = WIRE_VERSION;
    let p = pose(0.1, -0.2, 0.3);
    let percept = Percept {
        pose: p,
        neighbours: vec![NeighbourPercept {
            pose: p,
            velocity: Vec2::new(0.01, 0.0),
        }],
        ..Percept::default()
    };
    let msgs: Vec<(&str, Vec<u8>)> = vec![
        (
            "observation",
            ObservationMsg {
                wire: w,
                robot: "robot-0".into(),
                episode: 1,
                seq: 2,
                stamp_ns: 3,
                task: Task::Navigation,
                layout: OBSERVATION_LAYOUT_VERSION,
                obs: vec![0.5; 8],
            }
            .to_bytes(),
        ),
        (
            "action",
            ActionMsg {
                wire: w,
                robot: "robot-0".into(),
                episode: 1,
                seq: 2,
                stamp_ns: 3,
                bundle: "b".into(),
                bundle_version: "1".into(),
                action: [0.1, -0.2],
                classes: vec![1, 2],
            }
            .to_bytes(),
        ),
        (
            "wheels",
            WheelCommandMsg {
                wire: w,
                robot: "robot-0".into(),
                episode: 1,
                seq: 2,
                stamp_ns: 3,
                wheels: WheelSpeeds {
                    left: 100.0,
                    right: -50.0,
                },
            }
            .to_bytes(),
        ),
        (
            "percept",
            PerceptMsg {
                wire: w,
                robot: "robot-0".into(),
                episode: 1,
                seq: 2,
                stamp_ns: 3,
                percept,
            }
            .to_bytes(),
        ),
        (
            "pose",
            PoseMsg {
                wire: w,
                body: "robot-0".into(),
                stamp_ns: 3,
                pose: p,
            }
            .to_bytes(),
        ),
        (
            "status",
            StatusMsg {
                wire: w,
                robot: "robot-0".into(),
                stamp_ns: 3,
                mode: RobotMode::Stopped,
                reason: Some("no fresh sensing".into()),
                ticks: 4,
                interventions: 5,
                dropped: 6,
                stopped_ticks: 7,
                latency: vec![StageLatency {
                    stage: "total".into(),
                    count: 1,
                    p50_us: 1.0,
                    p99_us: 2.0,
                    max_us: 3.0,
                }],
            }
            .to_bytes(),
        ),
        (
            "sim-state",
            SimStateMsg {
                wire: w,
                episode: 1,
                step: 2,
                stamp_ns: 3,
                robots: vec!["robot-0".into()],
                poses: vec![p],
                prey: Some(Point::new(0.5, 0.5)),
                target: None,
                robot_contacts: 0,
                obstacle_contacts: 1,
                late_robots: vec![],
            }
            .to_bytes(),
        ),
        (
            "episode",
            EpisodeMsg {
                wire: w,
                episode: 1,
                steps: 2,
                success: true,
                collisions: 0,
                late_ticks: 3,
            }
            .to_bytes(),
        ),
    ];
    for (name, bytes) in &msgs {
        write("wire_messages", name, bytes);
    }
    let mut stream = vec![7u8, SENSORS_ID];
    stream.extend_from_slice(&SensorPacket::default().encode());
    stream.push(EMPTY_ID);
    stream.push(0x42);
    stream.push(IMAGE_ID);
    stream.extend(std::iter::repeat_n(9u8, IMAGE_SIZE));
    stream.extend_from_slice(&Command::drive(300, -300).encode());
    write("epuck_packets", "stream", &stream);
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models");
    for (name, dir) in [
        ("mappo", "mappo-rendezvous-3/3"),
        ("hcmarl", "hcmarl-rendezvous-3/1"),
    ] {
        let manifest = std::fs::read(models.join(dir).join("manifest.json")).unwrap();
        write("manifest", name, &manifest);
    }
    let actor = std::fs::read(models.join("mappo-rendezvous-3/3/actor.onnx")).unwrap();
    write("onnx_model", "actor", &actor);
    let fixture = hcswarm_bundle::fixtures::FixtureSpec::mappo("fx", "1", Task::Rendezvous, 1);
    for (file, bytes) in fixture.files() {
        write("onnx_model", &format!("fixture-{file}"), &bytes);
    }
}
