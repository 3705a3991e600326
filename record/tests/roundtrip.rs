//! A recorder on a real Zenoh session over loopback: what a swarm sends lands in the MCAP
//! file byte for byte with its keys and the senders' stamps, reads back with the mcap
//! crate's reader, and replays into a subscriber in the same order; a truncated file is
//! refused with its name.

use hcswarm_core::{RobotMode, StatusMsg, WIRE_VERSION, WireMessage};
use hcswarm_record::{MESSAGE_ENCODING, Recorder, replay, summarize};
use hcswarm_transport::loopback::{open_hub, wait_matching};
use hcswarm_transport::{ZenohEndpoints, open_session};
use std::time::{Duration, Instant};
use zenoh::Wait;

fn status(robot: &str, ticks: u64) -> Vec<u8> {
    StatusMsg {
        wire: WIRE_VERSION,
        robot: robot.into(),
        stamp_ns: 1_000_000 + ticks,
        mode: RobotMode::Running,
        reason: None,
        ticks,
        interventions: 0,
        dropped: 0,
        stopped_ticks: 0,
        latency: Vec::new(),
    }
    .to_bytes()
}

#[test]
fn a_recording_keeps_every_message_and_replays_it_in_order() {
    let (hub_session, hub) = open_hub(false).unwrap();
    let peer = ZenohEndpoints::new(&[], std::slice::from_ref(&hub));
    let recorder_session = open_session(&peer).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.mcap");
    let recorder = Recorder::start(&recorder_session, "lab", &path).unwrap();
    // The recorder's subscription has reached the hub when a publisher there matches it.
    let probe = hub_session
        .declare_publisher("hcswarm/lab/robot/robot-0/status")
        .wait()
        .unwrap();
    assert!(
        wait_matching(&probe, Duration::from_secs(10)),
        "the recorder never connected"
    );
    // 10 robots' statuses, 20 each, and a key of another swarm that must not be recorded.
    let mut sent = Vec::new();
    for tick in 0..20 {
        for r in 0..10 {
            let key = format!("hcswarm/lab/robot/robot-{r}/status");
            let bytes = status(&format!("robot-{r}"), tick);
            hub_session
                .put(&key, bytes.clone())
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .wait()
                .unwrap();
            sent.push((key, bytes));
        }
    }
    hub_session
        .put("hcswarm/other/robot/x/status", b"x".to_vec())
        .wait()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    while recorder.messages() < sent.len() as u64 {
        assert!(
            Instant::now() < deadline,
            "{} of {} recorded",
            recorder.messages(),
            sent.len()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let summary = recorder.finish().unwrap();
    assert_eq!(summary.messages, 200);
    assert_eq!(summary.channels.len(), 10);
    assert!(summary.channels.values().all(|&n| n == 20), "{summary:?}");

    // The file as another MCAP reader sees it.
    let bytes = std::fs::read(&path).unwrap();
    let stats = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("a summary section");
    // Each status also lands flat on its derived channel `/robot/<id>/status`.
    assert_eq!(stats.stats.as_ref().unwrap().message_count, 400);
    assert_eq!(summary.derived.len(), 10);
    assert!(
        summary
            .derived
            .values()
            .all(|(schema, n)| schema == "hcswarm.Status" && *n == 20),
        "{summary:?}"
    );
    assert!(!stats.chunk_indexes.is_empty(), "chunked");
    let recorded: Vec<(String, Vec<u8>, u64)> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.message_encoding == MESSAGE_ENCODING)
        .map(|m| (m.channel.topic.clone(), m.data.to_vec(), m.publish_time))
        .collect();
    let keys_and_bytes: Vec<(String, Vec<u8>)> = recorded
        .iter()
        .map(|(k, b, _)| (k.clone(), b.clone()))
        .collect();
    assert_eq!(
        keys_and_bytes, sent,
        "every message, byte for byte, in order"
    );
    for (_, bytes, publish_time) in &recorded {
        assert_eq!(
            *publish_time,
            StatusMsg::from_bytes(bytes).unwrap().stamp_ns
        );
    }

    // Replayed into a subscriber: the same bytes in the same order.
    let listener = open_session(&peer).unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let _sub = listener
        .declare_subscriber("hcswarm/lab/**")
        .callback(move |s| {
            let _ = tx.send((s.key_expr().to_string(), s.payload().to_bytes().to_vec()));
        })
        .wait()
        .unwrap();
    // A session's declarations arrive in order: once the hub matches the listener's second
    // subscription, it has its first.
    let _ready = listener
        .declare_subscriber("probe/listener")
        .wait()
        .unwrap();
    let probe = hub_session
        .declare_publisher("probe/listener")
        .wait()
        .unwrap();
    assert!(
        wait_matching(&probe, Duration::from_secs(10)),
        "the listener never connected"
    );
    assert_eq!(replay(&hub_session, &path, 10.0, None).unwrap(), 200);
    let mut heard = Vec::new();
    while let Ok(m) = rx.recv_timeout(Duration::from_secs(2)) {
        heard.push(m);
        if heard.len() == sent.len() {
            break;
        }
    }
    assert_eq!(heard, sent, "the replay is the recording");

    // A truncated file is refused, naming it.
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let err = summarize(&cut).unwrap_err().to_string();
    assert!(err.contains("cut.mcap") && err.contains("MCAP"), "{err}");
    assert!(replay(&hub_session, &cut, 1.0, None).is_err());
}
