//! Recording a real swarm: ten robots on Rendezvous in lock-step, the policy server, one
//! runtime per robot, a recorder on the hub (`hcswarm demo --record`'s stack). Nothing the stack sent is missing from the
//! file, every derived channel carries its schema, the recorded run re-runs bit for bit,
//! and a recording with one wheel command changed does not.

use hcswarm_core::{Task, WheelCommandMsg, WireMessage};
use hcswarm_record::{MESSAGE_ENCODING, summarize, verify};
use hcswarm_stack::{Sessions, StackBuilder};
use hcswarm_task::TaskConfig;
use hcswarm_transport::loopback::{open_hub, peer_of, wait_matching};
use hcswarm_transport::open_session;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;
use zenoh::Wait;

const SWARM: &str = "rec";

#[test]
fn a_recorded_ten_robot_run_loses_nothing_and_re_runs_bit_for_bit() {
    let _turn = crate::timed_stack_turn();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let mut task = TaskConfig::new(Task::Rendezvous, 10);
    task.episode_limit = 60;
    // The hub counts what was sent, key by key, beside the recorder.
    let mut stack = StackBuilder::new(SWARM, task.clone())
        .bundle(Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/mappo-rendezvous-3/3"))
        .seed(11)
        .episodes(Some(2))
        .sessions(Sessions::PerRobot)
        .action_deadline(Duration::from_millis(500))
        .record(&path)
        .count_messages(true)
        .start()
        .unwrap();
    let report = stack.wait_world().unwrap();
    let done = stack.shutdown().unwrap();
    let summary = done.recording.unwrap();
    let sent = done.message_counts;

    // Nothing lost: every key with as many messages as the counting subscriber saw, and as
    // many states as the node stepped.
    assert_eq!(summary.channels, sent, "recorded against sent");
    let steps: u64 = report.episodes.iter().map(|e| u64::from(e.steps)).sum();
    assert_eq!(report.episodes.len(), 2);
    assert_eq!(
        summary.channels[&format!("hcswarm/{SWARM}/sim/state")],
        steps
    );
    for r in 0..10 {
        let wheels = summary.channels[&format!("hcswarm/{SWARM}/robot/robot-{r}/wheels")];
        assert!(
            wheels >= steps - report.late_ticks,
            "robot-{r}: {wheels} of {steps}"
        );
    }
    // The derived channels, each with its schema.
    assert_eq!(
        summary.derived["/scene"],
        ("foxglove.SceneUpdate".to_owned(), steps)
    );
    assert_eq!(summary.derived["/poses"].0, "foxglove.FrameTransforms");
    assert_eq!(summary.derived["/robot/robot-3/status"].0, "hcswarm.Status");
    let bytes = std::fs::read(&path).unwrap();
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        let channel = &message.channel;
        if channel.message_encoding == MESSAGE_ENCODING {
            continue;
        }
        let schema = channel
            .schema
            .as_ref()
            .expect("a derived channel has a schema");
        assert_eq!(schema.encoding, "jsonschema");
        serde_json::from_slice::<serde_json::Value>(&schema.data).unwrap();
        serde_json::from_slice::<serde_json::Value>(&message.data).unwrap();
    }
    println!(
        "{} bytes for {:.1} robot-minutes of lock-step: {:.0} KiB per robot-minute of control at 10 Hz",
        bytes.len(),
        10.0 * steps as f64 * task.control_period_s as f64 / 60.0,
        bytes.len() as f64 / 1024.0 / (10.0 * steps as f64 * task.control_period_s as f64 / 60.0)
    );

    // Replayed into a subscriber: every raw message, the same bytes in the same order.
    let recorded: Vec<(String, Vec<u8>)> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.message_encoding == MESSAGE_ENCODING)
        .map(|m| (m.channel.topic.clone(), m.data.to_vec()))
        .collect();
    let (hub, hub_endpoint) = open_hub(false).unwrap();
    let listener = open_session(&peer_of(&hub_endpoint)).unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let _replayed = listener
        .declare_subscriber(format!("hcswarm/{SWARM}/**"))
        .callback(move |s| {
            let _ = tx.send((
                s.key_expr().as_str().to_owned(),
                s.payload().to_bytes().to_vec(),
            ));
        })
        .wait()
        .unwrap();
    let probe = hub
        .declare_publisher(format!("hcswarm/{SWARM}/sim/state"))
        .wait()
        .unwrap();
    assert!(
        wait_matching(&probe, Duration::from_secs(10)),
        "the listener's subscription"
    );
    let published = hcswarm_record::replay(&hub, &path, 20.0, None).unwrap();
    assert_eq!(published, recorded.len() as u64);
    let mut heard = Vec::with_capacity(recorded.len());
    while let Ok(m) = rx.recv_timeout(Duration::from_secs(3)) {
        heard.push(m);
        if heard.len() == recorded.len() {
            break;
        }
    }
    assert_eq!(heard.len(), recorded.len(), "messages lost in the replay");
    assert!(heard == recorded, "the replay is the recording, in order");

    // The run re-runs bit for bit.
    let verified = verify(&path).unwrap();
    assert!(verified.reproduced(), "{verified:?}");
    assert_eq!(verified.episodes, 2);
    assert_eq!(verified.ticks, steps);

    // One wheel command changed: the re-run leaves the recording there.
    let tampered = dir.path().join("tampered.mcap");
    let mut writer = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(&tampered).unwrap(),
    ))
    .unwrap();
    let mut channels = BTreeMap::new();
    let key = format!("hcswarm/{SWARM}/robot/robot-4/wheels");
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        let channel = &message.channel;
        if channel.message_encoding != MESSAGE_ENCODING {
            continue;
        }
        let id = *channels.entry(channel.topic.clone()).or_insert_with(|| {
            writer
                .add_channel(0, &channel.topic, MESSAGE_ENCODING, &BTreeMap::new())
                .unwrap()
        });
        let mut data = message.data.to_vec();
        if channel.topic == key {
            let mut w = WheelCommandMsg::from_bytes(&data).unwrap();
            if w.episode == 1 && w.seq == 20 {
                w.wheels.left += 200.0;
                data = w.to_bytes();
            }
        }
        writer
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: id,
                    sequence: message.sequence,
                    log_time: message.log_time,
                    publish_time: message.publish_time,
                },
                &data,
            )
            .unwrap();
    }
    writer.finish().unwrap();
    drop(writer);
    let diverged = verify(&tampered).unwrap();
    let divergence = diverged.divergence.expect("the tampered run diverges");
    assert!(divergence.contains("episode 1 step 21"), "{divergence}");
    assert_eq!(diverged.episodes, 1);
    assert!(summarize(&tampered).is_ok());
}
