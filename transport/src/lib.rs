//! Zenoh session settings shared by hcswarm's processes: the simulator node, the policy
//! server and every robot's runtime open their sessions through [`zenoh_config`].
//!
//! Sessions run in peer mode (or as clients of a router) with multicast scouting off, on the endpoints given, so tests
//! and demos only ever talk over loopback; [`ZenohEndpoints::low_latency`] switches on
//! Zenoh's low-latency unicast transport (QoS off), which every peer of a swarm must then use.
//!
//! [`loopback`] opens the sessions of a swarm on one host (tests, the demo, benchmarks): a
//! hub on a port the OS picks, read back, and peers that join it.
//!
//! [`ZenohSecurity`] locks a session down (mutual TLS, user-password, an access-control list,
//! a message-size cap; [`security`]); [`pki`] makes a swarm's test certificate authority.
//!
//! Under the low-latency transport, of two peers that learn of each other by gossip only the
//! one with the greater Zenoh id connects: that transport holds a single link, and when both
//! peers opened one at the same instant each kept the other's and refused its own, so both
//! links closed and the pair stayed unconnected (gossip does not retry).

pub mod loopback;
pub mod pki;
pub mod security;

pub use security::{MAX_MESSAGE_BYTES, TlsIdentity, UserCredentials, ZenohSecurity};
use serde::{Deserialize, Serialize};

/// Where a Zenoh session listens and what it connects to.
///
/// Sessions run in peer mode with multicast scouting off, so they only ever talk to the
/// endpoints named here (and peers those introduce).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ZenohEndpoints {
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
    pub listen: Vec<String>,
    /// Endpoints to connect to.
    pub connect: Vec<String>,
    /// Zenoh's low-latency unicast transport, with QoS off; peers found by gossip are then
    /// connected by the one with the greater Zenoh id only. Every session of a swarm must
    /// agree on it. By default off.
    #[serde(default)]
    pub low_latency: bool,
    /// Peer (the default: peers mesh among themselves) or client (connected to Zenoh routers
    /// only, listening nowhere: the topology with a router in the middle, where a router
    /// relays between clients but not between peers).
    #[serde(default)]
    pub mode: SessionMode,
    /// TLS, authentication, access control and the message-size cap.
    #[serde(default)]
    pub security: ZenohSecurity,
}

impl ZenohEndpoints {
    /// Listen on `listen`, connect to `connect`.
    pub fn new(listen: &[String], connect: &[String]) -> Self {
        Self {
            listen: listen.to_vec(),
            connect: connect.to_vec(),
            low_latency: false,
            mode: SessionMode::Peer,
            security: ZenohSecurity::default(),
        }
    }
}

/// How a session joins: as a peer of a mesh, or as a client of routers.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SessionMode {
    #[default]
    Peer,
    Client,
    /// A Zenoh router: relays between its clients and peers and to the routers it connects
    /// to (`hcswarm zenoh-router`).
    Router,
}

/// Batches in a link's transmit queue for data ([`zenoh_config`]; Zenoh's largest).
pub const TX_QUEUE_BATCHES: usize = 16;

/// A process that publishes for at most this many robots sends each message express (a
/// batch of its own, out at once); beyond, messages are batched, which for a burst of a
/// thousand robots' messages costs a few writes instead of a thousand
/// (`tests/benches/swarm_scale.rs`: at 1000 robots, CPU 1.80 -> 0.50 cores, p50 88 -> 19 ms).
/// Half the transmit queue: a tick's burst of express messages, one batch each, must fit
/// in it with room for the statuses while the transmit task is not running. At 32 a burst
/// of 20 overran the queue on a loaded host and dropped observations and answers (four
/// lock-step 20-robot demos side by side: 5 of 16 runs had robots stopped for a tick);
/// batching costs little when the link keeps up, since Zenoh batches only under
/// back-pressure (and holds a message 1 ms at most).
pub const EXPRESS_UP_TO_ROBOTS: usize = TX_QUEUE_BATCHES / 2;

/// Whether a process publishing for `robots` robots sends express ([`EXPRESS_UP_TO_ROBOTS`]).
pub fn express_for(robots: usize) -> bool {
    robots <= EXPRESS_UP_TO_ROBOTS
}

/// Longest a put with dropping congestion control waits for its link's queue, in
/// microseconds, before the message is dropped.
pub const DROP_WAIT_US: u64 = 5_000;

/// A Zenoh configuration for `endpoints`.
pub fn zenoh_config(endpoints: &ZenohEndpoints) -> zenoh::Result<zenoh::Config> {
    let mut config = zenoh::Config::default();
    match endpoints.mode {
        SessionMode::Peer => {
            config.insert_json5("mode", "\"peer\"")?;
            // A peer's `open` returns at once rather than waiting (up to `scouting/delay`,
            // with a warning when the mesh is still incomplete then) for every peer it was
            // given or learnt of by gossip to connect and send its declarations: no part of
            // hcswarm relies on that wait (a runtime waits for a policy server's subscriber,
            // the simulator node for every robot's, the tests for a publisher's match), and
            // the wait, which concurrent session starts on a busy host overran, only
            // delayed the start and warned.
            config.insert_json5("open/return_conditions/connect_scouted", "false")?;
        }
        SessionMode::Client => {
            if !endpoints.listen.is_empty() {
                return Err((format!(
                    "a Zenoh client listens nowhere, but listen endpoints {:?} are given",
                    endpoints.listen
                ))
                .into());
            }
            if endpoints.connect.is_empty() {
                return Err("a Zenoh client needs a router to connect to".into());
            }
            config.insert_json5("mode", "\"client\"")?;
            // A client started before its router keeps trying instead of exiting.
            config.insert_json5("connect/exit_on_failure", "false")?;
        }
        SessionMode::Router => {
            if endpoints.listen.is_empty() {
                return Err("a Zenoh router needs an endpoint to listen on".into());
            }
            config.insert_json5("mode", "\"router\"")?;
            // Routers it connects to may start later.
            config.insert_json5("connect/exit_on_failure", "false")?;
        }
    }
    config.insert_json5("scouting/multicast/enabled", "false")?;
    config.insert_json5(
        "listen/endpoints",
        &serde_json::to_string(&endpoints.listen)?,
    )?;
    config.insert_json5(
        "connect/endpoints",
        &serde_json::to_string(&endpoints.connect)?,
    )?;
    // hcswarm publishes with congestion control that drops (a tick never blocks on a slow
    // peer). Zenoh drops a message when no batch of its priority's queue frees within
    // `wait_before_drop`; with express messages (one batch each) and Zenoh's 2 batches a
    // queue, a 1 ms scheduling hiccup of its transmit task on a busy 2-core host dropped a
    // third action published in one burst. A 16-batch queue and a 5 ms wait, bounded and far
    // below a 50 ms action deadline, keep those, and the bursts of a process that publishes
    // for hundreds of robots at once (the node's percepts, a fleet's observations: 4 batches
    // dropped 4 % of a 1000-robot swarm's messages); a link that is really stalled still drops.
    config.insert_json5(
        "transport/link/tx/queue/size/data",
        &TX_QUEUE_BATCHES.to_string(),
    )?;
    config.insert_json5(
        "transport/link/tx/queue/congestion_control/drop/wait_before_drop",
        &DROP_WAIT_US.to_string(),
    )?;
    let all: Vec<&String> = endpoints.listen.iter().chain(&endpoints.connect).collect();
    endpoints.security.apply(&all, &mut config)?;
    if endpoints.low_latency {
        config.insert_json5("transport/unicast/lowlatency", "true")?;
        config.insert_json5("transport/unicast/qos/enabled", "false")?;
        config.insert_json5(
            "scouting/gossip/autoconnect_strategy",
            r#"{ peer: { to_router: "always", to_peer: "greater-zid" } }"#,
        )?;
    }
    Ok(config)
}

/// Opens a Zenoh session for `endpoints`.
pub fn open_session(endpoints: &ZenohEndpoints) -> zenoh::Result<zenoh::Session> {
    use zenoh::Wait;
    zenoh::open(zenoh_config(endpoints)?).wait()
}

/// Nanoseconds since the Unix epoch, the stamp every wire message carries.
pub fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}
