//! Emulated E-puck2s in closed loop: the emulator speaks the firmware's Wi-Fi protocol over
//! the simulator's dynamics and publishes motion-capture poses; each robot's runtime drives
//! its robot through the E-puck2 adapter (TCP) with its percept assembled from the pose
//! topic, the policy server serves the bundled Rendezvous model. Real time, 10 Hz.

use hcswarm_adapters::epuck::{EmulatorConfig, EpuckAdapter, EpuckConfig, EpuckEmulator};
use hcswarm_core::{SimStateMsg, Task, WireMessage};
use hcswarm_policy_server::{PolicyServer, ServerConfig};
use hcswarm_runtime::{Runtime, RuntimeConfig, RuntimeReport};
use hcswarm_sim::TaskConfig;
use hcswarm_transport::{ZenohEndpoints, free_loopback_port, open_session};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::time::{Duration, Instant};
use zenoh::Wait;

const SWARM: &str = "epuck";

#[test]
fn emulated_epucks_rendezvous_through_wifi_and_motion_capture_and_survive_a_wifi_drop() {
    let port = free_loopback_port().unwrap();
    let hub_endpoint = format!("tcp/127.0.0.1:{port}");
    let hub = open_session(&ZenohEndpoints::new(
        std::slice::from_ref(&hub_endpoint),
        &[],
    ))
    .unwrap();
    let peer = || {
        ZenohEndpoints::new(
            &["tcp/127.0.0.1:0".into()],
            std::slice::from_ref(&hub_endpoint),
        )
    };
    let keys = hcswarm_core::SwarmKeys::new(SWARM).unwrap();
    let step = Arc::new(AtomicU32::new(0));
    let s = step.clone();
    let _state = hub
        .declare_subscriber(keys.sim("state").unwrap())
        .callback(move |sample| {
            if let Ok(m) = SimStateMsg::from_bytes(&sample.payload().to_bytes()) {
                s.fetch_max(m.step, Ordering::Relaxed);
            }
        })
        .wait()
        .unwrap();

    let tokio = tokio::runtime::Runtime::new().unwrap();
    let repository = tempfile::tempdir().unwrap();
    let mut server = ServerConfig::new(SWARM, repository.path().to_owned(), "token");
    server.initial_bundle =
        Some(Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/mappo-rendezvous-3/3"));
    server.admin_addr = "127.0.0.1:0".parse().unwrap();
    server.zenoh = peer();
    let server = tokio.block_on(PolicyServer::start(server)).unwrap();

    let task = TaskConfig::new(Task::Rendezvous, 3);
    let mut emulator = EmulatorConfig::new(SWARM, task.clone(), 0, peer());
    emulator.seed = 11;
    let emulator = EpuckEmulator::start(emulator).unwrap();

    let stop = Arc::new(AtomicBool::new(false));
    let runtimes: Vec<_> = emulator
        .addresses()
        .iter()
        .enumerate()
        .map(|(i, addr)| {
            let robot = format!("robot-{i}");
            let config = RuntimeConfig::new(SWARM, &robot, task.clone(), peer());
            let epuck = EpuckConfig::new(&addr.to_string());
            let stop = stop.clone();
            std::thread::spawn(move || -> (RuntimeReport, u64) {
                let mut runtime = Runtime::connect(config).unwrap();
                let task = runtime.config().task.clone();
                let mut adapter =
                    EpuckAdapter::new(runtime.session(), SWARM, &robot, &task, &epuck).unwrap();
                let report = runtime.run(&mut adapter, &stop).unwrap();
                (report, adapter.link().connections())
            })
        })
        .collect();

    // Wi-Fi lost for half a second two ticks in: every robot stops, reconnects and carries on.
    let deadline = Instant::now() + Duration::from_secs(60);
    while step.load(Ordering::Relaxed) < 2 {
        assert!(Instant::now() < deadline, "the emulator never ticked");
        std::thread::sleep(Duration::from_millis(5));
    }
    emulator.cut_links(Duration::from_millis(500));
    let report = emulator.join().unwrap();
    stop.store(true, Ordering::Relaxed);
    let robots: Vec<(RuntimeReport, u64)> =
        runtimes.into_iter().map(|r| r.join().unwrap()).collect();
    tokio.block_on(server.shutdown());

    let episode = &report.episodes[0];
    assert!(episode.success, "{episode:?}");
    assert_eq!(episode.collisions, 0, "{episode:?}");
    for (r, connections) in &robots {
        assert!(*connections >= 2, "reconnected after the outage: {r:?}");
        assert!(r.sense_failures >= 2, "the outage held the robot: {r:?}");
        assert!(r.ticks > r.stopped_ticks, "{r:?}");
    }
}
