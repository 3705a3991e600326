//! A locked-down swarm on loopback: real Zenoh sessions over mutual TLS with the swarm's
//! access-control list. Peers without a certificate of the swarm's authority get nothing and
//! deliver nothing; a robot cannot publish another robot's observations, actions or poses;
//! a message over the size cap is dropped; a wrong password keeps a peer out; only a policy
//! server's failover token reaches the other policy servers.

use hcswarm_transport::loopback::{
    ANY_LOOPBACK_PORT, bound_endpoints, open_listening, wait_matching,
};
use hcswarm_transport::pki::write_swarm_pki;
use hcswarm_transport::security::{
    CAPTURE_BRIDGE, POLICY_SERVER, TlsIdentity, UserCredentials, router_config,
    swarm_access_control,
};
use hcswarm_transport::{SessionMode, ZenohEndpoints, ZenohSecurity, open_session};
use std::collections::HashSet;
use std::path::Path;
use std::sync::Mutex;
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::qos::CongestionControl;
use zenoh::sample::Locality;

const SWARM: &str = "lab";

/// A TLS listener on loopback, on a port the operating system picks (read back after).
const ANY_TLS_PORT: &str = "tls/127.0.0.1:0";

/// Zenoh's runtimes are shared by the sessions of a process; the tests take turns.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

struct Pki {
    dir: tempfile::TempDir,
}

impl Pki {
    fn new(identities: &[&str]) -> Self {
        let dir = tempfile::tempdir().unwrap();
        let ids: Vec<String> = identities.iter().map(|s| s.to_string()).collect();
        write_swarm_pki(
            dir.path(),
            &ids,
            &["localhost".into(), "127.0.0.1".into()],
            2,
        )
        .unwrap();
        let robots: Vec<String> = ids
            .iter()
            .filter(|id| id.starts_with("robot-"))
            .cloned()
            .collect();
        let acl = swarm_access_control(SWARM, &robots).unwrap();
        std::fs::write(dir.path().join("acl.json5"), acl.to_string()).unwrap();
        Self { dir }
    }

    fn security(&self, identity: &str) -> ZenohSecurity {
        ZenohSecurity {
            tls: Some(TlsIdentity::in_dir(self.dir.path(), identity)),
            access_control: Some(self.dir.path().join("acl.json5")),
            ..ZenohSecurity::default()
        }
    }

    /// A session of `identity` listening where the others meet, with that endpoint.
    fn hub(&self, identity: &str) -> (zenoh::Session, String) {
        open_listening(&endpoints(
            &[ANY_TLS_PORT.into()],
            &[],
            self.security(identity),
        ))
        .unwrap()
    }

    /// A session of `identity` listening on a port of its own and connecting to `hub`.
    fn peer(&self, identity: &str, hub: &str) -> zenoh::Session {
        open_session(&endpoints(
            &[ANY_TLS_PORT.into()],
            &[hub.to_owned()],
            self.security(identity),
        ))
        .unwrap()
    }
}

fn endpoints(listen: &[String], connect: &[String], security: ZenohSecurity) -> ZenohEndpoints {
    let mut z = ZenohEndpoints::new(listen, connect);
    z.security = security;
    z
}

fn wait_peers(session: &zenoh::Session, peers: usize, what: &str) {
    let deadline = Instant::now() + Duration::from_secs(15);
    loop {
        let n = session
            .info()
            .peers_zid()
            .wait()
            .collect::<HashSet<_>>()
            .len();
        if n >= peers {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "{what}: {n} of {peers} peers after 15 s"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn wait_routers(session: &zenoh::Session, what: &str) {
    let deadline = Instant::now() + Duration::from_secs(15);
    while session.info().routers_zid().wait().count() == 0 {
        assert!(Instant::now() < deadline, "{what}: no router after 15 s");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Waits until `sender` knows of another session's subscription to `rest`, so that what it
/// puts there is routed to that session (a put before that goes nowhere, and a forgery that
/// goes nowhere would pass for one the ACL dropped).
fn wait_subscribed(sender: &zenoh::Session, rest: &str, what: &str) {
    // Only remote subscriptions count: the sender's own would match at once.
    let probe = sender
        .declare_publisher(key(rest))
        .allowed_destination(Locality::Remote)
        .wait()
        .unwrap();
    assert!(
        wait_matching(&probe, Duration::from_secs(15)),
        "{what}: no subscription to {rest} after 15 s"
    );
}

type Heard = Receiver<(String, Vec<u8>)>;

fn listen(session: &zenoh::Session, key: &str) -> (Heard, zenoh::pubsub::Subscriber<()>) {
    let (tx, rx) = channel();
    let sub = session
        .declare_subscriber(key)
        .callback(move |s| {
            let _ = tx.send((s.key_expr().to_string(), s.payload().to_bytes().to_vec()));
        })
        .wait()
        .unwrap();
    (rx, sub)
}

fn key(rest: &str) -> String {
    format!("hcswarm/{SWARM}/{rest}")
}

fn put(session: &zenoh::Session, rest: &str, payload: &[u8]) {
    session
        .put(key(rest), payload.to_vec())
        .congestion_control(CongestionControl::Block)
        .wait()
        .unwrap();
}

/// Collects what `heard` receives until `done` says it has everything, or 10 s.
fn collect_until(
    heard: &Heard,
    done: impl Fn(&[(String, Vec<u8>)]) -> bool,
) -> Vec<(String, Vec<u8>)> {
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut got = Vec::new();
    while !done(&got) && Instant::now() < deadline {
        if let Ok(m) = heard.recv_timeout(Duration::from_millis(50)) {
            got.push(m);
        }
    }
    // The quiet window under test: what must not arrive and did not travel ahead of an
    // awaited message on the same link (a duplicate, a session that must stay unconnected)
    // has this long to show up. What travels ahead of one (every forgery here) is settled
    // by then; nothing that must arrive depends on this window.
    std::thread::sleep(Duration::from_millis(200));
    got.extend(heard.try_iter());
    got
}

/// A positive control: `sender` puts `rest`, to which `heard`'s session subscribed (and
/// `sender` knows it, [`wait_subscribed`]); once it arrives, whatever `sender` sent that
/// session before on the same path has been delivered or dropped.
fn control(sender: &zenoh::Session, rest: &str, heard: &Heard) {
    put(sender, rest, b"control");
    let expected = key(rest);
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match heard.recv_timeout(left) {
            Ok((k, _)) if k == expected => return,
            Ok(_) => {}
            Err(_) => panic!("the control message on {rest} did not arrive in 10 s"),
        }
    }
}

/// Follows the swarm's failover tokens (with history) and sends each one's key.
fn follow_tokens(session: &zenoh::Session) -> (Heard, zenoh::pubsub::Subscriber<()>) {
    let (tx, rx) = channel();
    let sub = session
        .liveliness()
        .declare_subscriber(key("policy-server/*"))
        .history(true)
        .callback(move |s| {
            let _ = tx.send((s.key_expr().to_string(), format!("{:?}", s.kind()).into()));
        })
        .wait()
        .unwrap();
    (rx, sub)
}

/// A forged failover token from `impostor`, robot-1 (an earlier start than any server's,
/// and a wildcard), then a real one from `server`; what `heard`, the tokens `follower`
/// follows, gets of them.
fn forged_then_real_token(
    impostor: &zenoh::Session,
    server: &zenoh::Session,
    follower: &zenoh::Session,
    heard: &Heard,
) -> Vec<String> {
    // A subscription of the follower's declared after its token subscription: declarations
    // of one session arrive in order, so once the impostor knows of this one, the token
    // subscription has reached it (or the router between them) too. Robot-1's own wheel
    // speeds on this key, sent behind the forged tokens, are the positive control; no other
    // session subscribes to them.
    let (wheels, _control) = listen(follower, &key("robot/robot-1/wheels"));
    wait_subscribed(impostor, "robot/robot-1/wheels", "the follower");
    let forged = [
        impostor
            .liveliness()
            .declare_token(key("policy-server/00000000000000000000-evil"))
            .wait()
            .unwrap(),
        impostor
            .liveliness()
            .declare_token(key("policy-server/*"))
            .wait()
            .unwrap(),
    ];
    // Declarations and puts of a session leave it in order, and a router relays them in
    // order: once the control arrived, the forged tokens were delivered or refused.
    control(impostor, "robot/robot-1/wheels", &wheels);
    let real_key = key("policy-server/00000000000000000001-b");
    let real = server.liveliness().declare_token(&real_key).wait().unwrap();
    let got = collect_until(heard, |got| got.iter().any(|(k, _)| *k == real_key));
    drop((forged, real));
    payloads(&got)
}

fn payloads(got: &[(String, Vec<u8>)]) -> Vec<String> {
    got.iter()
        .map(|(k, p)| format!("{k}={}", String::from_utf8_lossy(p)))
        .collect()
}

#[test]
fn a_robot_cannot_publish_what_another_robot_or_a_service_publishes() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let pki = Pki::new(&["robot-0", "robot-1", POLICY_SERVER, CAPTURE_BRIDGE]);
    let (server, hub) = pki.hub(POLICY_SERVER);
    let peer = |id: &str| pki.peer(id, &hub);
    let robot0 = peer("robot-0");
    let robot1 = peer("robot-1");
    let capture = peer(CAPTURE_BRIDGE);
    for (s, what) in [
        (&server, "server"),
        (&robot0, "robot-0"),
        (&robot1, "robot-1"),
    ] {
        wait_peers(s, 3, what);
    }
    // Every sender must know of each subscription its puts are for before it sends, or a
    // forgery could go nowhere and pass for one the ACL dropped. A publisher matches any
    // one subscription, and robot-0's below covers every key, so the policy server's is
    // declared and awaited first.
    let (server_heard, _b) = listen(&server, &key("robot/*/obs"));
    wait_subscribed(
        &robot1,
        "robot/robot-1/obs",
        "robot-1, the server's subscription",
    );
    wait_subscribed(
        &robot0,
        "robot/robot-0/obs",
        "robot-0, the server's subscription",
    );
    let (robot0_heard, _a) = listen(&robot0, &key("**"));
    // Only robot-0's subscription covers actions.
    for (s, what) in [
        (&robot1, "robot-1"),
        (&capture, "the capture bridge"),
        (&server, "the server"),
    ] {
        wait_subscribed(
            s,
            "robot/robot-0/action",
            &format!("{what}, robot-0's subscription"),
        );
    }

    // robot-1 forges what only the policy server, the capture bridge and robot-0 may send,
    // then sends what it may: its own status and observation, behind the forgeries on the
    // same links.
    put(&robot1, "robot/robot-0/action", b"forged");
    put(&robot1, "mocap/robot-0/pose", b"forged");
    put(&robot1, "robot/robot-0/obs", b"forged");
    put(&robot1, "robot/robot-0/wheels", b"forged");
    put(&robot1, "robot/robot-1/status", b"real");
    put(&robot1, "robot/robot-1/obs", b"real");
    // The capture bridge may not send actions either; the policy server no poses.
    put(&capture, "robot/robot-0/action", b"forged");
    put(&capture, "mocap/robot-0/pose", b"real");
    put(&server, "mocap/robot-0/pose", b"forged");
    put(&server, "robot/robot-0/action", b"real");
    put(&robot0, "robot/robot-0/obs", b"real");

    let robot0_got = collect_until(&robot0_heard, |got| {
        got.iter().filter(|(_, p)| p == b"real").count() >= 5
    });
    let server_got = collect_until(&server_heard, |got| {
        got.iter().filter(|(_, p)| p == b"real").count() >= 2
    });
    let mut robot0_real: Vec<String> = payloads(&robot0_got);
    robot0_real.sort();
    assert_eq!(
        robot0_real,
        [
            key("mocap/robot-0/pose=real"),
            key("robot/robot-0/action=real"),
            key("robot/robot-0/obs=real"), // its own, delivered in its session
            key("robot/robot-1/obs=real"),
            key("robot/robot-1/status=real"),
        ],
        "robot-0 heard exactly the messages of their rightful senders"
    );
    let mut server_real = payloads(&server_got);
    server_real.sort();
    assert_eq!(
        server_real,
        [key("robot/robot-0/obs=real"), key("robot/robot-1/obs=real")],
        "the policy server heard each robot's own observation only"
    );
    for s in [robot0, robot1, capture, server] {
        s.close().wait().unwrap();
    }
}

#[test]
fn a_peer_without_a_certificate_of_the_swarm_gets_nothing_and_delivers_nothing() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let pki = Pki::new(&["robot-0", POLICY_SERVER]);
    // Another authority's certificate with the policy server's very name.
    let stranger = Pki::new(&[POLICY_SERVER]);
    let (server, hub) = pki.hub(POLICY_SERVER);
    let robot0 = pki.peer("robot-0", &hub);
    wait_peers(&robot0, 1, "robot-0");

    let plain_tcp = open_session(&endpoints(
        &[],
        &[hub.replacen("tls/", "tcp/", 1)],
        ZenohSecurity::default(),
    ))
    .unwrap();
    let wrong_authority = open_session(&endpoints(
        &[],
        std::slice::from_ref(&hub),
        stranger.security(POLICY_SERVER),
    ))
    .unwrap();
    // TLS that trusts the swarm's authority but shows no certificate of its own.
    let mut no_client_cert = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"peer\"".to_owned()),
        ("scouting/multicast/enabled", "false".to_owned()),
        ("connect/endpoints", serde_json::to_string(&[&hub]).unwrap()),
        (
            "transport/link/tls/root_ca_certificate",
            serde_json::to_string(&pki.dir.path().join("ca.pem")).unwrap(),
        ),
        (
            "transport/link/tls/verify_name_on_connect",
            "false".to_owned(),
        ),
    ] {
        no_client_cert.insert_json5(k, &v).unwrap();
    }
    let no_client_cert = zenoh::open(no_client_cert).wait().unwrap();

    let intruders = [plain_tcp, wrong_authority, no_client_cert];
    let heard: Vec<_> = intruders.iter().map(|s| listen(s, "**")).collect();
    let (robot0_heard, _r) = listen(&robot0, &key("robot/robot-0/action"));
    wait_subscribed(
        &server,
        "robot/robot-0/action",
        "the server, robot-0's subscription",
    );
    for intruder in &intruders {
        put(intruder, "robot/robot-0/action", b"intruder");
    }
    for _ in 0..5 {
        put(&server, "robot/robot-0/action", b"real");
        // The quiet window under test: an intruder that got in would hear these actions
        // over half a second (no message of the swarm can prove it stays out).
        std::thread::sleep(Duration::from_millis(100));
    }
    let got = collect_until(&robot0_heard, |got| got.len() >= 5);
    assert!(
        got.iter().all(|(_, p)| p == b"real") && got.len() == 5,
        "robot-0 heard the policy server's five actions and nothing else: {:?}",
        payloads(&got)
    );
    for (i, (intruder, (rx, _sub))) in intruders.iter().zip(&heard).enumerate() {
        let peers = intruder.info().peers_zid().wait().count();
        assert_eq!(peers, 0, "intruder {i} is connected to {peers} peers");
        // Its own put reaches its own subscriber, nothing else does.
        let got: Vec<_> = rx.try_iter().filter(|(_, p)| p != b"intruder").collect();
        assert!(got.is_empty(), "intruder {i} heard {:?}", payloads(&got));
    }
    for s in intruders.into_iter().chain([robot0, server]) {
        s.close().wait().unwrap();
    }
}

#[test]
fn a_message_over_the_size_cap_is_dropped_and_the_next_one_arrives() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let pki = Pki::new(&["robot-0", POLICY_SERVER]);
    let mut capped = pki.security("robot-0");
    capped.max_message_bytes = Some(256 << 10);
    let (server, hub) = pki.hub(POLICY_SERVER);
    let robot0 = open_session(&endpoints(&[], std::slice::from_ref(&hub), capped)).unwrap();
    wait_peers(&robot0, 1, "robot-0");
    let (heard, _s) = listen(&robot0, &key("robot/robot-0/action"));
    wait_subscribed(&server, "robot/robot-0/action", "the server");
    // The three go out in order on one link: once the small one arrived, the big one has
    // been dropped, not delayed.
    let big = vec![b'x'; 1 << 20];
    let under = vec![b'y'; 200 << 10];
    put(&server, "robot/robot-0/action", &big);
    put(&server, "robot/robot-0/action", &under);
    put(&server, "robot/robot-0/action", b"small");
    let got = collect_until(&heard, |got| got.iter().any(|(_, p)| p == b"small"));
    let sizes: Vec<usize> = got.iter().map(|(_, p)| p.len()).collect();
    assert_eq!(
        sizes,
        [200 << 10, 5],
        "the 1 MiB message is dropped, the 200 KiB one under the 256 KiB cap and the small one arrive"
    );
    robot0.close().wait().unwrap();
    server.close().wait().unwrap();
}

fn secret(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn a_peer_with_a_wrong_password_is_kept_out() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let users = secret(dir.path(), "users", "robot-0:s3cret\nrobot-1:other\n");
    let (server, hub) = open_listening(&endpoints(
        &[ANY_LOOPBACK_PORT.into()],
        &[],
        ZenohSecurity {
            users_file: Some(users),
            ..ZenohSecurity::default()
        },
    ))
    .unwrap();
    let with = |user: &str, password: &str| ZenohSecurity {
        user: Some(UserCredentials {
            user: user.into(),
            password_file: secret(dir.path(), &format!("{user}-{password}"), password),
        }),
        ..ZenohSecurity::default()
    };
    let good = open_session(&endpoints(
        &[],
        std::slice::from_ref(&hub),
        with("robot-0", "s3cret"),
    ))
    .unwrap();
    let wrong = open_session(&endpoints(
        &[],
        std::slice::from_ref(&hub),
        with("robot-0", "guess"),
    ))
    .unwrap();
    let none = open_session(&endpoints(
        &[],
        std::slice::from_ref(&hub),
        ZenohSecurity::default(),
    ))
    .unwrap();
    let (heard, _s) = listen(&server, &key("robot/*/obs"));
    wait_peers(&good, 1, "the robot with the right password");
    wait_subscribed(
        &good,
        "robot/robot-0/obs",
        "the robot with the right password",
    );
    for (s, tag) in [(&wrong, "wrong"), (&none, "none"), (&good, "good")] {
        put(s, "robot/robot-0/obs", tag.as_bytes());
    }
    let got = collect_until(&heard, |got| got.iter().any(|(_, p)| p == b"good"));
    assert_eq!(payloads(&got), [key("robot/robot-0/obs=good")]);
    for (s, what) in [(&wrong, "wrong password"), (&none, "no credentials")] {
        assert_eq!(s.info().peers_zid().wait().count(), 0, "{what} connected");
    }
    for s in [good, wrong, none, server] {
        s.close().wait().unwrap();
    }
}

#[test]
fn the_locked_down_router_relays_only_what_the_acl_allows() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let pki_dir = dir.path().join("pki");
    let ids: Vec<String> = ["robot-0", "robot-1", POLICY_SERVER, "router"]
        .map(String::from)
        .into();
    write_swarm_pki(&pki_dir, &ids, &["router".into()], 2).unwrap();
    let acl = swarm_access_control(SWARM, &ids[..2]).unwrap();
    std::fs::write(pki_dir.join("acl.json5"), acl.to_string()).unwrap();
    // The router configuration `hcswarm zenoh-pki` writes, on loopback.
    let config = router_config(&pki_dir.to_string_lossy(), ANY_TLS_PORT, acl);
    let config = zenoh::Config::from_json5(&config.to_string()).unwrap();
    let router = zenoh::open(config).wait().unwrap();
    let hub = bound_endpoints(&router)
        .into_iter()
        .next()
        .expect("the router listens");

    let security = |id: &str| ZenohSecurity {
        tls: Some(TlsIdentity::in_dir(&pki_dir, id)),
        access_control: Some(pki_dir.join("acl.json5")),
        ..ZenohSecurity::default()
    };
    let client = |id: &str| {
        let mut z = endpoints(&[], std::slice::from_ref(&hub), security(id));
        z.mode = SessionMode::Client;
        open_session(&z).unwrap()
    };
    let server = client(POLICY_SERVER);
    let robot0 = client("robot-0");
    let robot1 = client("robot-1");
    for (s, what) in [
        (&server, "server"),
        (&robot0, "robot-0"),
        (&robot1, "robot-1"),
    ] {
        wait_routers(s, what);
    }
    let (heard, _s) = listen(&robot0, &key("robot/robot-0/action"));
    let (status, _c) = listen(&robot0, &key("robot/robot-1/status"));
    // A client sends a put only where the router told it a subscription is.
    wait_subscribed(&robot1, "robot/robot-0/action", "robot-1");
    wait_subscribed(&robot1, "robot/robot-1/status", "robot-1");
    wait_subscribed(&server, "robot/robot-0/action", "the server");
    put(&robot1, "robot/robot-0/action", b"forged");
    // Robot-1's own status, behind the forgery on its link to the router and on the
    // router's to robot-0: once it arrived, the forgery was relayed or dropped, before the
    // real action is sent.
    control(&robot1, "robot/robot-1/status", &status);
    put(&server, "robot/robot-0/action", b"real");
    let got = collect_until(&heard, |got| got.iter().any(|(_, p)| p == b"real"));
    assert_eq!(payloads(&got), [key("robot/robot-0/action=real")]);
    // Failover across the router: a second server hears the first one's token only.
    let standby = client(POLICY_SERVER);
    wait_routers(&standby, "standby");
    let (tokens, _t) = follow_tokens(&standby);
    assert_eq!(
        forged_then_real_token(&robot1, &server, &standby, &tokens),
        [key("policy-server/00000000000000000001-b=Put")],
        "the router relayed the server's token and none of robot-1's"
    );
    standby.close().wait().unwrap();
    for s in [robot0, robot1, server, router] {
        s.close().wait().unwrap();
    }
}

#[test]
fn only_a_policy_server_may_declare_a_failover_token() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let pki = Pki::new(&["robot-0", "robot-1", POLICY_SERVER]);
    let (server_a, hub) = pki.hub(POLICY_SERVER);
    let server_b = pki.peer(POLICY_SERVER, &hub);
    let robot1 = pki.peer("robot-1", &hub);
    for (s, what) in [(&server_a, "server a"), (&server_b, "server b")] {
        wait_peers(s, 2, what);
    }
    let (heard, _s) = follow_tokens(&server_a);
    assert_eq!(
        forged_then_real_token(&robot1, &server_b, &server_a, &heard),
        [key("policy-server/00000000000000000001-b=Put")],
        "server a heard the other server's token, none of robot-1's"
    );
    for s in [robot1, server_b, server_a] {
        s.close().wait().unwrap();
    }
}
