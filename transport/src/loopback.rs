//! Sessions on one host, for tests, demos and benchmarks: a hub that listens on a port the
//! operating system picks and reads it back (a port is never found free and bound again,
//! which races under parallel tests), peers that join it, and waits on a condition with a
//! deadline instead of fixed sleeps.

use crate::{ZenohEndpoints, open_session};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// Listen on loopback, on a port the operating system picks.
pub const ANY_LOOPBACK_PORT: &str = "tcp/127.0.0.1:0";

/// The endpoints `session` listens on, with the ports it was given (e.g.
/// `tcp/127.0.0.1:40123` for a session listening on [`ANY_LOOPBACK_PORT`]).
pub fn bound_endpoints(session: &zenoh::Session) -> Vec<String> {
    session
        .info()
        .locators()
        .wait()
        .iter()
        .map(|l| l.to_string())
        .collect()
}

/// Opens a session for `endpoints` (listening on a port 0 of its choice) and returns it
/// with the first endpoint it listens on.
pub fn open_listening(endpoints: &ZenohEndpoints) -> zenoh::Result<(zenoh::Session, String)> {
    let session = open_session(endpoints)?;
    let bound = bound_endpoints(&session)
        .into_iter()
        .next()
        .ok_or("the session listens on no endpoint")?;
    Ok((session, bound))
}

/// Opens a hub: a peer listening on [`ANY_LOOPBACK_PORT`], with `low_latency` as every
/// session of the swarm must agree; returns it with the endpoint the others connect to.
pub fn open_hub(low_latency: bool) -> zenoh::Result<(zenoh::Session, String)> {
    let mut endpoints = ZenohEndpoints::new(&[ANY_LOOPBACK_PORT.to_owned()], &[]);
    endpoints.low_latency = low_latency;
    open_listening(&endpoints)
}

/// The endpoints of a peer that joins `hub` and listens on a loopback port of its own, so
/// peers that learn of each other through the hub connect directly.
pub fn peer_of(hub: &str) -> ZenohEndpoints {
    ZenohEndpoints::new(&[ANY_LOOPBACK_PORT.to_owned()], &[hub.to_owned()])
}

/// Polls `condition` every 5 ms until it holds or `within` has passed; whether it held.
pub fn wait_until(within: Duration, mut condition: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + within;
    loop {
        if condition() {
            return true;
        }
        if Instant::now() >= deadline {
            return false;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Waits until `publisher` has a matching subscriber (another session declared one and the
/// declaration arrived), at most `within`; whether it has.
pub fn wait_matching(publisher: &zenoh::pubsub::Publisher<'_>, within: Duration) -> bool {
    wait_until(within, || {
        publisher
            .matching_status()
            .wait()
            .is_ok_and(|s| s.matching())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hub_reads_back_its_port_and_a_peer_reaches_it() {
        let (hub, endpoint) = open_hub(false).unwrap();
        let port: u16 = endpoint.rsplit(':').next().unwrap().parse().unwrap();
        assert!(
            endpoint.starts_with("tcp/127.0.0.1:") && port != 0,
            "{endpoint}"
        );
        let peer = open_session(&peer_of(&endpoint)).unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        let _sub = hub
            .declare_subscriber("loopback/test")
            .callback(move |s| {
                let _ = tx.send(s.payload().to_bytes().to_vec());
            })
            .wait()
            .unwrap();
        let publisher = peer.declare_publisher("loopback/test").wait().unwrap();
        assert!(wait_matching(&publisher, Duration::from_secs(10)));
        publisher.put(vec![7u8]).wait().unwrap();
        assert_eq!(rx.recv_timeout(Duration::from_secs(10)).unwrap(), vec![7u8]);
    }

    #[test]
    fn waiting_gives_up_at_the_deadline() {
        let started = Instant::now();
        assert!(!wait_until(Duration::from_millis(30), || false));
        assert!(started.elapsed() >= Duration::from_millis(30));
        assert!(wait_until(Duration::ZERO, || true));
    }
}
