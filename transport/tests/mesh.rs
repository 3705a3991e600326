//! Real Zenoh sessions on loopback: peers that only know a hub find each other by gossip and
//! end up fully connected, on both transports.

use hcswarm_transport::loopback::{open_hub, peer_of};
use hcswarm_transport::open_session;
use std::collections::HashSet;
use std::sync::Mutex;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// Opens a hub and `peers` sessions connecting to it, all at once; returns after every
/// peer is connected to every other session, or panics naming the ones that are not.
fn full_mesh(peers: usize, low_latency: bool) {
    let (hub, hub_endpoint) = open_hub(low_latency).unwrap();
    let mut peer = peer_of(&hub_endpoint);
    peer.low_latency = low_latency;
    let sessions: Vec<zenoh::Session> = std::thread::scope(|scope| {
        let opening: Vec<_> = (0..peers)
            .map(|_| scope.spawn(|| open_session(&peer).unwrap()))
            .collect();
        opening.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let missing: Vec<(usize, usize)> = sessions
            .iter()
            .enumerate()
            .map(|(i, s)| (i, s.info().peers_zid().wait().collect::<HashSet<_>>().len()))
            .filter(|&(_, connected)| connected < peers)
            .collect();
        if missing.is_empty() {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "low latency {low_latency}: after 10 s, peers (index, sessions connected of {peers}) short of the mesh: {missing:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    for s in sessions {
        s.close()
            .wait()
            .unwrap_or_else(|e| panic!("low latency {low_latency}: {e}"));
    }
    hub.close()
        .wait()
        .unwrap_or_else(|e| panic!("low latency {low_latency}: {e}"));
}

/// Zenoh's runtimes are shared by every session of a process: sessions closing in one test
/// stalled the gossip of another, so the tests of this file take turns.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

#[test]
fn peers_introduced_by_a_hub_connect_to_each_other() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    for _ in 0..5 {
        full_mesh(6, false);
    }
}

/// The low-latency transport holds one link per pair: two peers opening one at the same
/// instant closed both and stayed apart (5 runs of 5 failed); only the greater Zenoh id
/// connects now, and that race is gone. Ignored as a reproducer of what remains: 9 runs of
/// 120 still failed, on a deadlock inside Zenoh (docs/runtime.md, "Latency").
#[test]
#[ignore = "Zenoh 1.10's low-latency transport deadlocks now and then while peers connect (docs/runtime.md)"]
fn the_same_over_the_low_latency_transport() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    for _ in 0..5 {
        full_mesh(6, true);
    }
}
