//! The whole stack on loopback as `hcswarm demo` builds it (`hcswarm_stack`), each part with
//! its own Zenoh session: a hub session the others connect to, a policy server with the
//! bundled Navigation model, the simulator node (lock-step) and one runtime per robot. Faults injected while robots drive: the policy
//! server dies and comes back, a bundle is swapped, malformed messages arrive.

use hcswarm_core::{
    ActionMsg, RobotTopic, SwarmKeys, Task, WheelCommandMsg, WheelSpeeds, WireMessage,
};
use hcswarm_runtime::RuntimeReport;
use hcswarm_sim_node::SimNodeReport;
use hcswarm_stack::{Sessions, Stack, StackBuilder};
use hcswarm_task::TaskConfig;
use hcswarm_transport::loopback::wait_until;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use zenoh::Wait;

const SWARM: &str = "e2e";
const TOKEN: &str = "secret";

fn bundle_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/mappo-navigation-3/3")
}

/// Every wheel command and action seen on the bus.
#[derive(Default)]
struct Bus {
    wheels: Vec<WheelCommandMsg>,
    actions: Vec<ActionMsg>,
}

/// The stack of `hcswarm demo` with the bus logged at its hub.
struct Swarm {
    stack: Stack,
    bus: Arc<Mutex<Bus>>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl Swarm {
    /// Navigation with 3 robots for one lock-step episode from `seed`.
    fn start(seed: u64) -> Self {
        Self::start_with(seed, false)
    }

    /// As [`Swarm::start`], every session on the low-latency transport if `low_latency`.
    fn start_with(seed: u64, low_latency: bool) -> Self {
        let stack = StackBuilder::new(SWARM, TaskConfig::new(Task::Navigation, 3))
            .bundle(bundle_dir())
            .admin_token(TOKEN)
            .seed(seed)
            .low_latency(low_latency)
            .sessions(Sessions::PerRobot)
            .action_deadline(Duration::from_millis(150))
            .runtime_config(|config| config.metrics_addr = Some("127.0.0.1:0".parse().unwrap()))
            .start()
            .unwrap();
        let keys = SwarmKeys::new(SWARM).unwrap();
        let bus = Arc::new(Mutex::new(Bus::default()));
        let b = bus.clone();
        let wheels = stack
            .hub()
            .declare_subscriber(keys.all_robots(RobotTopic::Wheels))
            .callback(move |s| {
                if let Ok(m) = WheelCommandMsg::from_bytes(&s.payload().to_bytes()) {
                    b.lock().unwrap().wheels.push(m);
                }
            })
            .wait()
            .unwrap();
        let b = bus.clone();
        let actions = stack
            .hub()
            .declare_subscriber(keys.all_robots(RobotTopic::Action))
            .callback(move |s| {
                if let Ok(m) = ActionMsg::from_bytes(&s.payload().to_bytes()) {
                    b.lock().unwrap().actions.push(m);
                }
            })
            .wait()
            .unwrap();
        Self {
            stack,
            bus,
            _subscribers: vec![wheels, actions],
        }
    }

    /// The highest tick any wheel command answered so far.
    fn tick(&self) -> u64 {
        self.bus
            .lock()
            .unwrap()
            .wheels
            .iter()
            .map(|w| w.seq)
            .max()
            .unwrap_or(0)
    }

    fn wait_for_tick(&self, tick: u64) {
        assert!(
            wait_until(Duration::from_secs(60), || self.tick() >= tick),
            "the swarm stalled before tick {tick}"
        );
    }

    /// Waits for the episode's end; the node's report and every runtime's.
    fn finish(mut self) -> (SimNodeReport, Vec<RuntimeReport>, Bus) {
        let node = self.stack.wait_world().unwrap();
        let report = self.stack.shutdown().unwrap();
        let reports = report
            .robots
            .into_iter()
            .map(|o| o.result.unwrap())
            .collect();
        let bus = std::mem::take(&mut *self.bus.lock().unwrap());
        (node, reports, bus)
    }
}

#[test]
fn a_dead_policy_server_stops_every_robot_and_its_return_resumes_them() {
    dead_policy_server(false);
}

/// The same over Zenoh's low-latency transport: the restarted server must be found again
/// by gossip. A reproducer, not part of the suite: 3 runs of 15 failed (a runtime never heard
/// the restarted server) before `hcswarm-transport` let only the greater Zenoh id connect,
/// 0 of 14 since; it stays out of the suite because that transport still deadlocks inside
/// Zenoh now and then while peers connect (docs/runtime.md, "Latency").
#[test]
#[ignore = "Zenoh 1.10's low-latency transport deadlocks now and then while peers connect (docs/runtime.md)"]
fn the_same_over_the_low_latency_transport() {
    dead_policy_server(true);
}

/// Kill the policy server mid-episode: every robot stops within 2 ticks; restart it: the
/// robots resume and complete the task.
fn dead_policy_server(low_latency: bool) {
    let mut swarm = Swarm::start_with(3, low_latency);
    swarm.wait_for_tick(20);
    let killed_at = swarm.tick();
    swarm.stack.stop_server();
    swarm.wait_for_tick(killed_at + 15);
    let restarted_at = swarm.tick();
    swarm.stack.restart_server().unwrap();
    let (node, reports, bus) = swarm.finish();

    // From two ticks after the kill until the restart, every wheel command is a stop.
    let outage: Vec<&WheelCommandMsg> = bus
        .wheels
        .iter()
        .filter(|w| w.seq >= killed_at + 2 && w.seq < restarted_at)
        .collect();
    assert!(
        outage.len() >= 3 * 10,
        "{} commands in the outage",
        outage.len()
    );
    assert!(outage.iter().all(|w| w.wheels == WheelSpeeds::STOP));
    // Before the kill the robots drove, and after the restart they finished the task.
    assert!(
        bus.wheels
            .iter()
            .any(|w| w.seq < killed_at && w.wheels != WheelSpeeds::STOP)
    );
    let episode = &node.episodes[0];
    assert!(episode.success, "{episode:?}");
    assert_eq!(episode.collisions, 0);
    for r in &reports {
        assert!(r.stopped_ticks >= 10, "{r:?}");
        assert!(r.ticks > r.stopped_ticks, "{r:?}");
    }
}

#[test]
fn a_hot_swap_mid_episode_loses_no_tick() {
    let swarm = Swarm::start(4);
    swarm.wait_for_tick(30);
    // Version 4: the same networks under another version, pushed and activated over HTTP.
    let staged = tempfile::tempdir().unwrap();
    let files = hcswarm_bundle::read_bundle(&bundle_dir()).unwrap();
    let mut manifest = files.manifest.clone();
    manifest.version = "4".into();
    let response = crate::upload_bundle(
        &swarm.stack.admin_url().unwrap(),
        TOKEN,
        &manifest,
        &files.files,
        true,
    );
    assert!(response.status().is_success(), "{:?}", response.text());
    drop(staged);
    let (node, reports, bus) = swarm.finish();
    let episode = &node.episodes[0];
    assert!(episode.success, "{episode:?}");
    assert_eq!((episode.late_ticks, node.late_ticks), (0, 0));
    assert!(reports.iter().all(|r| r.stopped_ticks == 0), "{reports:?}");
    let versions: std::collections::BTreeSet<&str> = bus
        .actions
        .iter()
        .map(|a| a.bundle_version.as_str())
        .collect();
    assert_eq!(versions.into_iter().collect::<Vec<_>>(), ["3", "4"]);
}

#[test]
fn malformed_messages_are_dropped_and_counted_and_nobody_stops() {
    let swarm = Swarm::start(5);
    swarm.wait_for_tick(10);
    let keys = SwarmKeys::new(SWARM).unwrap();
    // The hub injects: every part connects to it and declared its subscribers there, so
    // these puts cannot be lost to a mesh still forming around a new session.
    for topic in [RobotTopic::Action, RobotTopic::Percept, RobotTopic::Wheels] {
        let key = keys.robot("robot-1", topic).unwrap();
        swarm
            .stack
            .hub()
            .put(&key, b"\x93not a message".to_vec())
            .wait()
            .unwrap();
    }
    // Robot 1's Prometheus metrics count the two bad messages it got, while it drives.
    let metrics: SocketAddr = swarm.stack.metrics_addr("robot-1").unwrap();
    let injected_at = swarm.tick();
    swarm.wait_for_tick(injected_at + 5);
    let text = reqwest::blocking::get(format!("http://{metrics}/metrics"))
        .unwrap()
        .text()
        .unwrap();
    let value = |series: &str| -> f64 {
        text.lines()
            .find_map(|l| l.strip_prefix(series))
            .unwrap_or_else(|| panic!("no {series} in\n{text}"))
            .trim()
            .parse()
            .unwrap()
    };
    assert!(
        value(r#"hcswarm_runtime_dropped_total{robot="robot-1"}"#) >= 2.0,
        "{text}"
    );
    assert!(
        value(r#"hcswarm_runtime_ticks_total{robot="robot-1"}"#) >= 10.0,
        "{text}"
    );
    assert_eq!(value(r#"hcswarm_runtime_stopped{robot="robot-1"}"#), 0.0);
    assert!(text.contains(r#"hcswarm_runtime_stage_seconds_count{robot="robot-1",stage="total"}"#));
    let (node, reports, _) = swarm.finish();
    assert!(node.episodes[0].success);
    assert!(node.dropped >= 1, "the node counts the bad wheel command");
    let robot_1 = &reports[1];
    assert!(robot_1.dropped >= 2, "{robot_1:?}");
    assert!(reports.iter().all(|r| r.stopped_ticks == 0), "{reports:?}");
}
