//! The whole stack at 10, 100, 300 and 1000 simulated robots on this host: the simulator
//! node in real time at 10 Hz (Navigation, the arena grown with the team), the policy
//! server with the bundled MAPPO model, every robot's runtime with its safety filter, all
//! robots' runtimes over one Zenoh session (`run_fleet`, as `hcswarm runtime --robots`).
//!
//! Each team size runs in a child process of its own (this binary again), so memory and
//! threads do not carry over. Figures per size: sense -> wheels p50 / p99 (the runtimes'
//! `total` stage: percept stamp to wheel command out, merged over every robot), the share of
//! robot-ticks stopped (no action within the 50 ms deadline, or no fresh percept), over the
//! whole run and after its first 2 s (the start-up, while Zenoh builds the routes of every
//! new key: each robot's status, sent once a second, says how many it had stopped by
//! then), the node's late ticks (a robot's command missing when the tick came), collisions,
//! CPU in cores (of this host's), resident memory per robot (the process's growth from before the
//! runtimes start, over the team), and messages per second (percepts, observations,
//! actions and wheel commands counted from the reports, plus the node's states).
//!
//! Run with: `cargo bench -p hcswarm-tests --bench swarm_scale`
//! (`HCSWARM_SCALE_ROBOTS=10,100` picks the sizes, `HCSWARM_SCALE_SECONDS` the seconds of
//! control per size, 30 by default).

use hcswarm_adapters::{RobotAdapter, SimAdapter, SimNode, SimNodeConfig, StepMode};
use hcswarm_core::{SimStateMsg, StatusMsg, Task, WireMessage};
use hcswarm_policy_server::{PolicyServer, ServerConfig};
use hcswarm_runtime::{RuntimeConfig, Stage, run_fleet};
use hcswarm_sim::TaskConfig;
use hcswarm_transport::{ZenohEndpoints, free_loopback_port, open_session};
use hdrhistogram::Histogram;
use std::collections::HashMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

const SWARM: &str = "scale";
const CHILD_ENV: &str = "HCSWARM_SCALE_CHILD";

fn main() {
    if let Ok(n) = std::env::var(CHILD_ENV) {
        child(n.parse().expect("a robot count"));
        return;
    }
    let sizes: Vec<usize> = std::env::var("HCSWARM_SCALE_ROBOTS")
        .unwrap_or_else(|_| "10,100,300,1000".into())
        .split(',')
        .map(|s| s.trim().parse().expect("robot counts"))
        .collect();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "swarm_scale: {} s of control per size, {cores} cores",
        seconds()
    );
    println!(
        "| robots | ticks | sense->wheels p50 | p99 | stopped robot-ticks | after the first 2 s | late node ticks | collisions | CPU (cores) | RSS per robot | messages/s |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    let mut stages = Vec::new();
    for n in sizes {
        let out = std::process::Command::new(std::env::current_exe().unwrap())
            .env(CHILD_ENV, n.to_string())
            .stderr(std::process::Stdio::inherit())
            .output()
            .expect("running a size");
        let text = String::from_utf8_lossy(&out.stdout);
        match text.lines().find(|l| l.starts_with('|')) {
            Some(row) if out.status.success() => println!("{row}"),
            _ => println!("| {n} | failed: {} |", text.trim()),
        }
        stages.extend(
            text.lines()
                .filter_map(|l| l.strip_prefix(STAGES))
                .map(str::to_owned),
        );
    }
    // Where the time goes: each stage of the runtimes' loop, merged over every robot.
    println!();
    println!(
        "| robots |{}",
        Stage::ALL
            .map(|s| format!(" {} p50 / p99 |", s.name()))
            .concat()
    );
    println!("|---|{}", "---|".repeat(Stage::ALL.len()));
    for row in stages {
        println!("{row}");
    }
}

/// Ticks of the start-up (2 s at 10 Hz), counted apart from the steady state.
const START_UP_TICKS: u64 = 20;

/// Marks the child's line of per-stage latencies.
const STAGES: &str = "stages:";

fn seconds() -> u64 {
    std::env::var("HCSWARM_SCALE_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(30)
}

/// User and system CPU time of this process.
fn cpu_time() -> Duration {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap();
    let fields: Vec<&str> = stat[stat.rfind(')').unwrap() + 2..].split(' ').collect();
    // utime and stime, fields 14 and 15 of proc(5), in clock ticks of 1/100 s.
    let ticks: u64 = fields[11].parse::<u64>().unwrap() + fields[12].parse::<u64>().unwrap();
    Duration::from_millis(ticks * 10)
}

/// Resident memory of this process, bytes.
fn rss() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    let line = status.lines().find(|l| l.starts_with("VmRSS:")).unwrap();
    line.split_whitespace()
        .nth(1)
        .unwrap()
        .parse::<u64>()
        .unwrap()
        * 1024
}

fn child(n: usize) {
    let tokio = tokio::runtime::Runtime::new().unwrap();
    let hub = format!("tcp/127.0.0.1:{}", free_loopback_port().unwrap());
    let peer = || ZenohEndpoints::new(&["tcp/127.0.0.1:0".into()], std::slice::from_ref(&hub));
    let repository = tempfile::tempdir().unwrap();
    let mut server_config = ServerConfig::new(SWARM, repository.path().to_owned(), "t");
    server_config.initial_bundle =
        Some(Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/mappo-navigation-3/3"));
    server_config.admin_addr = "127.0.0.1:0".parse().unwrap();
    server_config.zenoh = ZenohEndpoints::new(std::slice::from_ref(&hub), &[]);
    let server = tokio.block_on(PolicyServer::start(server_config)).unwrap();

    let ticks = seconds() * 10;
    let mut task = TaskConfig::new(Task::Navigation, n);
    task.episode_limit = ticks as u32;
    let mut node = SimNodeConfig::new(SWARM, task.clone(), peer());
    node.episodes = Some(1);
    node.mode = StepMode::RealTime;
    node.ready_timeout = Duration::from_secs(120);
    let configs: Vec<RuntimeConfig> = node
        .robots
        .iter()
        .map(|robot| {
            let mut config = RuntimeConfig::new(SWARM, robot, task.clone(), peer());
            config.policy_timeout = Duration::from_secs(120);
            config
        })
        .collect();
    // The states tell when the ticks start.
    let watcher = open_session(&peer()).unwrap();
    let states = Arc::new(AtomicU64::new(0));
    let counter = states.clone();
    let _states = watcher
        .declare_subscriber(format!("hcswarm/{SWARM}/sim/state"))
        .callback(move |s| {
            if SimStateMsg::from_bytes(&s.payload().to_bytes()).is_ok() {
                counter.fetch_add(1, Ordering::Relaxed);
            }
        })
        .wait()
        .unwrap();
    // Each robot's newest status (ticks and stopped ticks so far), for the start-up's share.
    let newest: Arc<Mutex<HashMap<String, (u64, u64)>>> = Arc::default();
    let sink = newest.clone();
    let _statuses = watcher
        .declare_subscriber(format!("hcswarm/{SWARM}/robot/*/status"))
        .callback(move |s| {
            if let Ok(m) = StatusMsg::from_bytes(&s.payload().to_bytes()) {
                let mut newest = sink.lock().unwrap();
                newest.insert(m.robot, (m.ticks, m.stopped_ticks));
            }
        })
        .wait()
        .unwrap();
    let before = rss();
    let session = open_session(&peer()).unwrap();
    let stop = AtomicBool::new(false);
    let never = AtomicBool::new(false);
    let (node_report, outcomes, steady, start_up) = std::thread::scope(|scope| {
        let fleet = scope.spawn(|| {
            run_fleet(
                &session,
                configs,
                |session, config| {
                    SimAdapter::with_express(session, SWARM, &config.robot, config.express)
                        .map(|a| Box::new(a) as Box<dyn RobotAdapter>)
                        .map_err(|e| e.to_string())
                },
                &stop,
            )
        });
        let node = scope.spawn(|| SimNode::run(node, &never));
        // Steady state: from the tenth tick to the end of the episode.
        while states.load(Ordering::Relaxed) < 10 && !node.is_finished() {
            std::thread::sleep(Duration::from_millis(20));
        }
        let (cpu0, t0, resident) = (cpu_time(), Instant::now(), rss());
        // The first 2 s of ticks: what every robot had stopped by then, by its statuses
        // (one a second each, so up to a second later).
        while states.load(Ordering::Relaxed) < START_UP_TICKS && !node.is_finished() {
            std::thread::sleep(Duration::from_millis(20));
        }
        std::thread::sleep(Duration::from_millis(1100));
        let start_up = newest.lock().unwrap().clone();
        let report = node.join().unwrap().expect("the node runs");
        let steady = (cpu_time() - cpu0, t0.elapsed(), resident);
        stop.store(true, Ordering::Relaxed);
        (report, fleet.join().unwrap(), steady, start_up)
    });
    tokio.block_on(server.shutdown());

    let mut total =
        Histogram::<u64>::new_with_bounds(1, 60_000_000, hcswarm_runtime::SIGNIFICANT_FIGURES)
            .unwrap();
    let mut per_stage = Stage::ALL.map(|_| total.clone());
    let (mut robot_ticks, mut stopped, mut failed) = (0u64, 0u64, 0usize);
    let (mut later_ticks, mut later_stopped) = (0u64, 0u64);
    for outcome in &outcomes {
        match (&outcome.result, &outcome.latencies) {
            (Ok(report), Some(latencies)) => {
                robot_ticks += report.ticks;
                stopped += report.stopped_ticks + report.sense_failures;
                // A robot without a status by then counts whole; its sensing failures (a
                // status does not count them) all count as later, so this share is an upper
                // bound.
                let (ticks0, stopped0) = start_up.get(&outcome.robot).copied().unwrap_or((0, 0));
                later_ticks += report.ticks.saturating_sub(ticks0);
                later_stopped +=
                    report.stopped_ticks.saturating_sub(stopped0) + report.sense_failures;
                total.add(latencies.histogram(Stage::Total)).unwrap();
                for (h, stage) in per_stage.iter_mut().zip(Stage::ALL) {
                    h.add(latencies.histogram(stage)).unwrap();
                }
            }
            _ => failed += 1,
        }
    }
    assert_eq!(failed, 0, "every robot ran");
    let episode = &node_report.episodes[0];
    let (cpu, wall, resident) = steady;
    let node_ticks = u64::from(episode.steps);
    // Percept, observation, action and wheel command per robot-tick, a state per tick.
    let messages = (node_ticks * n as u64 + 3 * robot_ticks + node_ticks) as f64;
    let run_s = node_ticks as f64 * f64::from(task.control_period_s);
    println!(
        "| {n} | {node_ticks} | {:.1} ms | {:.1} ms | {:.3} % | {:.3} % | {} | {} | {:.2} | {:.0} KiB | {:.0} |",
        total.value_at_quantile(0.5) as f64 / 1000.0,
        total.value_at_quantile(0.99) as f64 / 1000.0,
        100.0 * stopped as f64 / robot_ticks.max(1) as f64,
        100.0 * later_stopped as f64 / later_ticks.max(1) as f64,
        node_report.late_ticks,
        episode.collisions,
        cpu.as_secs_f64() / wall.as_secs_f64(),
        resident.saturating_sub(before) as f64 / 1024.0 / n as f64,
        messages / run_s,
    );
    let ms = |h: &Histogram<u64>, q: f64| h.value_at_quantile(q) as f64 / 1000.0;
    println!(
        "{STAGES}| {n} |{}",
        per_stage
            .iter()
            .map(|h| format!(" {:.2} / {:.2} ms |", ms(h, 0.5), ms(h, 0.99)))
            .collect::<String>()
    );
}
