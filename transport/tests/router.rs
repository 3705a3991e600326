//! A Zenoh router in the middle (`SessionMode::Router`, as `hcswarm zenoh-router` runs it),
//! on loopback: clients of two swarms meet at it, every message of a swarm reaches that
//! swarm's subscribers through the router, and no message crosses to the other swarm.

use hcswarm_transport::loopback::{ANY_LOOPBACK_PORT, open_listening};
use hcswarm_transport::{SessionMode, ZenohEndpoints, open_session};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

#[test]
fn two_swarms_on_one_router_do_not_see_each_other() {
    let mut router = ZenohEndpoints::new(&[ANY_LOOPBACK_PORT.to_owned()], &[]);
    router.mode = SessionMode::Router;
    let (router, endpoint) = open_listening(&router).unwrap();
    let mut client = ZenohEndpoints::new(&[], std::slice::from_ref(&endpoint));
    client.mode = SessionMode::Client;
    let received: Arc<Mutex<Vec<(String, String)>>> = Arc::default();
    let mut subscribers = Vec::new();
    let mut sessions = Vec::new();
    for swarm in ["alpha", "beta"] {
        let session = open_session(&client).unwrap();
        let log = received.clone();
        subscribers.push(
            session
                .declare_subscriber(format!("hcswarm/{swarm}/**"))
                .callback(move |s| {
                    log.lock()
                        .unwrap()
                        .push((swarm.to_owned(), s.key_expr().as_str().to_owned()))
                })
                .wait()
                .unwrap(),
        );
        sessions.push(session);
    }
    let publisher = open_session(&client).unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    // Until both subscriptions have reached the router, puts may go nowhere: repeat, every
    // 50 ms, until each swarm has heard one (the sleep paces the retries; the loop ends on
    // what arrived, not on time).
    while {
        let got = received.lock().unwrap();
        !(got.iter().any(|(s, _)| s == "alpha") && got.iter().any(|(s, _)| s == "beta"))
    } {
        assert!(
            Instant::now() < deadline,
            "no message through the router in 10 s"
        );
        for swarm in ["alpha", "beta"] {
            publisher
                .put(format!("hcswarm/{swarm}/robot/robot-0/obs"), "x")
                .wait()
                .unwrap();
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    for (swarm, key) in received.lock().unwrap().iter() {
        assert!(
            key.starts_with(&format!("hcswarm/{swarm}/")),
            "swarm {swarm} received {key}"
        );
    }
    for s in sessions.into_iter().chain([publisher, router]) {
        s.close().wait().unwrap();
    }
}
