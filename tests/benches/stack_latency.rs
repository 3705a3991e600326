//! Sense -> wheels latency of the whole loop, against a raw Zenoh ping-pong between the same
//! two processes in the same run.
//!
//! The parent process runs the policy server (the bundled Navigation model) and a raw echo;
//! a child process (this binary again) runs 10 robot runtimes, each driven by a clock
//! adapter that senses a fixed percept at the control rate. Per rate and transport the
//! child pings the echo from 10 threads at that rate (the baseline: the same two processes,
//! the same message size, the same wake-ups), then runs the runtimes, in 4 alternating
//! rounds; each phase takes at least 1000 samples over its rounds. Figures: the runtimes'
//! `total` stage (percept stamp to wheel command out, filter included) and `policy` stage
//! (observation out to action in), the raw round trip, and the goal ratios of the
//! swarm-runtime issue: p50 <= 1.5 x (raw p50 + inference) and p99 <= 2 x raw p99.
//!
//! Run with: `cargo bench -p hcswarm-tests --bench stack_latency`
//! (`HCSWARM_BENCH_SAMPLES` sets the samples per phase, default 1000;
//! `HCSWARM_BENCH_TRANSPORT=default` or `low-latency` measures one transport only;
//! `HCSWARM_BENCH_RECORDER=1` measures each rate twice more, back to back, with a recorder
//! attached to the swarm in the server's process, writing every message to MCAP: the
//! recorder's cost on the loop, in the same run).

use hcswarm_adapters::{AdapterError, RobotAdapter, Sensed};
use hcswarm_core::{Task, WheelSpeeds};
use hcswarm_inference::{BatchInput, Engine};
use hcswarm_policy_server::{PolicyServer, ServerConfig};
use hcswarm_runtime::{Runtime, RuntimeConfig, Stage};
use hcswarm_sim::{Env, TaskConfig};
use hcswarm_transport::loopback::{ANY_LOOPBACK_PORT, open_listening};
use hcswarm_transport::{ZenohEndpoints, now_ns, open_session};
use hdrhistogram::Histogram;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use zenoh::Wait;

const SWARM: &str = "latency";
const ROBOTS: usize = 10;
const CHILD_ENV: &str = "HCSWARM_LATENCY_CHILD";

fn bundle_dir() -> std::path::PathBuf {
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models");
    let mut versions: Vec<_> = std::fs::read_dir(models.join("mappo-navigation-3"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    versions.sort();
    versions.pop().expect("a bundled Navigation model")
}

fn samples() -> u64 {
    std::env::var("HCSWARM_BENCH_SAMPLES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1000)
}

/// Microseconds, as the runtime's histograms hold them.
fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 60_000_000, 3).unwrap()
}

fn record(h: &mut Histogram<u64>, d: Duration) {
    h.saturating_record((d.as_nanos() as u64 / 1000).max(1));
}

fn us(h: &Histogram<u64>, q: f64) -> f64 {
    h.value_at_quantile(q) as f64
}

fn endpoints(listen: Option<&str>, connect: Option<&str>, low_latency: bool) -> ZenohEndpoints {
    let mut z = ZenohEndpoints::new(
        &listen.map(str::to_owned).into_iter().collect::<Vec<_>>(),
        &connect.map(str::to_owned).into_iter().collect::<Vec<_>>(),
    );
    z.low_latency = low_latency;
    z
}

fn main() {
    match std::env::var(CHILD_ENV) {
        Ok(args) => child(&args),
        Err(_) => parent(),
    }
}

/// Inference p50 of the served bundle at batch 1, in microseconds.
fn inference_p50_us(bundle: &Path) -> f64 {
    let bundle = hcswarm_bundle::read_bundle(bundle).unwrap();
    let engine = Engine::load(&bundle, None).unwrap();
    let d = bundle.manifest.observation.size;
    let obs: Vec<f32> = (0..d).map(|i| (i as f32 * 0.37).sin()).collect();
    let history: Vec<f32> = (0..bundle.manifest.history)
        .flat_map(|_| obs.iter().copied())
        .collect();
    let input = BatchInput {
        obs: &obs,
        history: &history,
        batch: 1,
    };
    let mut h = histogram();
    for i in 0..2200 {
        let t = Instant::now();
        std::hint::black_box(engine.infer(0, &input).unwrap());
        if i >= 200 {
            record(&mut h, t.elapsed());
        }
    }
    us(&h, 0.5)
}

/// Whether to measure each rate with a recorder attached as well (`HCSWARM_BENCH_RECORDER=1`).
fn recorder_modes() -> Vec<bool> {
    match std::env::var("HCSWARM_BENCH_RECORDER").as_deref() {
        Ok("1") => vec![false, true, false, true],
        _ => vec![false],
    }
}

/// The transports to measure: both, or the one `HCSWARM_BENCH_TRANSPORT` names (`default`
/// or `low-latency`).
fn transports() -> Vec<bool> {
    match std::env::var("HCSWARM_BENCH_TRANSPORT").as_deref() {
        Ok("default") => vec![false],
        Ok("low-latency") => vec![true],
        _ => vec![false, true],
    }
}

fn parent() {
    let bundle = bundle_dir();
    let inference = inference_p50_us(&bundle);
    println!(
        "Policy: {} (inference p50 at batch 1: {inference:.1} us); {ROBOTS} robots; samples per phase: {}",
        bundle.display(),
        samples()
    );
    println!();
    println!(
        "| transport | rate | recorder | raw ping-pong p50 / p99 (us) | policy round trip p50 / p99 (us) | sense -> wheels p50 / p99 (us) | p50 / (raw p50 + inference) | p99 / raw p99 |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    let tokio = tokio::runtime::Runtime::new().unwrap();
    let mut hops = Vec::new();
    for low_latency in transports() {
        for (hz, recorded) in [10u32, 30]
            .into_iter()
            .flat_map(|hz| recorder_modes().into_iter().map(move |r| (hz, r)))
        {
            let repository = tempfile::tempdir().unwrap();
            let mut config = ServerConfig::new(SWARM, repository.path().to_owned(), "t");
            config.initial_bundle = Some(bundle.clone());
            config.admin_addr = "127.0.0.1:0".parse().unwrap();
            config.zenoh = endpoints(Some(ANY_LOOPBACK_PORT), None, low_latency);
            let server = tokio.block_on(PolicyServer::start(config)).unwrap();
            let endpoint = server.zenoh_listening().remove(0);
            // The raw echo lives in the server's process, on a session of its own, and
            // answers from a thread of its own as the server answers from its worker.
            // On a known port the robots' process connects to directly, so the raw path never
            // depends on peers finding each other through the server.
            let (echo, echo_endpoint) = open_listening(&endpoints(
                Some(ANY_LOOPBACK_PORT),
                Some(&endpoint),
                low_latency,
            ))
            .unwrap();
            let (ping_tx, pings) = mpsc::channel::<(String, zenoh::bytes::ZBytes)>();
            let _echo = echo
                .declare_subscriber(format!("hcswarm/{SWARM}/ping/*"))
                .callback(move |sample| {
                    let key = sample.key_expr().as_str().replace("/ping/", "/pong/");
                    let _ = ping_tx.send((key, sample.payload().clone()));
                })
                .wait()
                .unwrap();
            // The recorder, on a session of its own in the server's process.
            let recording = tempfile::tempdir().unwrap();
            let recorder_session = recorded.then(
                || // Listening too, so the robots' sessions link to it directly, as to the server.
                open_session(&endpoints(
                    Some("tcp/127.0.0.1:0"),
                    Some(&endpoint),
                    low_latency,
                ))
                .unwrap(),
            );
            let recorder = recorder_session.as_ref().map(|session| {
                hcswarm_record::Recorder::start(session, SWARM, &recording.path().join("run.mcap"))
                    .unwrap()
            });
            let replier = echo.clone();
            let echo_thread = std::thread::spawn(move || {
                for (key, payload) in pings {
                    let _ = replier
                        .put(key, payload)
                        .congestion_control(zenoh::qos::CongestionControl::Block)
                        .express(true)
                        .wait();
                }
            });
            let out = std::process::Command::new(std::env::current_exe().unwrap())
                .env(
                    CHILD_ENV,
                    format!("{endpoint},{hz},{},{echo_endpoint}", u8::from(low_latency)),
                )
                .stderr(std::process::Stdio::inherit())
                .output()
                .unwrap();
            assert!(out.status.success(), "the robots' process failed");
            let figures: Vec<f64> = String::from_utf8_lossy(&out.stdout)
                .split_whitespace()
                .map(|v| v.parse().unwrap())
                .collect();
            let [raw50, raw99, pol50, pol99, tot50, tot99, lost] = figures[..] else {
                panic!("child printed {figures:?}");
            };
            if lost > 0.0 {
                println!("({lost} raw pings got no echo within 1 s)");
            }
            let transport = if low_latency {
                "low latency"
            } else {
                "default"
            };
            let recorder = match recorder {
                Some(r) => {
                    let summary = r.finish().unwrap();
                    format!("{} messages", summary.messages)
                }
                None => "-".to_owned(),
            };
            println!(
                "| {transport} | {hz} Hz | {recorder} | {raw50:.0} / {raw99:.0} | {pol50:.0} / {pol99:.0} | {tot50:.0} / {tot99:.0} | {:.2} | {:.2} |",
                tot50 / (raw50 + inference),
                tot99 / raw99
            );
            hops.push(format!(
                "{transport} {hz} Hz{}: {}",
                if recorded { " recorded" } else { "" },
                hop_medians(&server.metrics().render())
            ));
            tokio.block_on(server.shutdown());
            drop(_echo);
            drop(echo);
            let _ = echo_thread.join();
        }
    }
    println!();
    println!(
        "Policy-server hops, medians (runtimes stamp their observations, so `wire` is the robot's publish to the server's callback):"
    );
    for line in hops {
        println!("- {line}");
    }
}

/// Each server hop's median as its histogram bucket bounds it (`<= X us`, buckets a factor 2
/// apart), from the Prometheus text of `hcswarm_policy_hop_seconds`.
fn hop_medians(metrics: &str) -> String {
    let mut out = Vec::new();
    for hop in ["wire", "queue", "prepare", "inference", "publish"] {
        let label = format!("hop=\"{hop}\"");
        let mut buckets: Vec<(f64, f64)> = Vec::new();
        for line in metrics.lines() {
            let Some(rest) = line.strip_prefix("hcswarm_policy_hop_seconds_bucket{") else {
                continue;
            };
            if !rest.contains(&label) {
                continue;
            }
            let le = rest
                .split("le=\"")
                .nth(1)
                .and_then(|v| v.split('"').next())
                .and_then(|v| v.parse::<f64>().ok())
                .unwrap_or(f64::INFINITY);
            let count = line
                .rsplit(' ')
                .next()
                .and_then(|v| v.parse::<f64>().ok())
                .unwrap_or(0.0);
            buckets.push((le, count));
        }
        buckets.sort_by(|a, b| a.0.total_cmp(&b.0));
        let total = buckets.last().map_or(0.0, |b| b.1);
        let median = buckets
            .iter()
            .find(|b| total > 0.0 && b.1 >= total / 2.0)
            .map_or("-".to_owned(), |b| format!("<= {:.0} us", b.0 * 1e6));
        out.push(format!("{hop} {median}"));
    }
    out.join(", ")
}

/// A robot that senses the same percept at the control rate and drops its wheel commands.
struct ClockAdapter {
    percept: hcswarm_core::Percept,
    period: Duration,
    next: Instant,
    seq: u64,
    ticks: Arc<std::sync::atomic::AtomicU64>,
}

impl RobotAdapter for ClockAdapter {
    fn sense(&mut self, _timeout: Duration) -> Result<Option<Sensed>, AdapterError> {
        std::thread::sleep(self.next.saturating_duration_since(Instant::now()));
        self.next += self.period;
        self.seq += 1;
        self.ticks.fetch_add(1, Ordering::Relaxed);
        Ok(Some(Sensed {
            percept: self.percept.clone(),
            episode: 0,
            seq: self.seq,
            stamp_ns: now_ns(),
            ..Sensed::default()
        }))
    }

    fn actuate(&mut self, _sensed: &Sensed, _wheels: WheelSpeeds) -> Result<(), AdapterError> {
        Ok(())
    }

    fn stop(&mut self) {}
}

/// Alternating rounds of raw ping-pong and runtimes per run, so that the machine's drift
/// over the run (these VMs' wake-up latency moves within minutes) weighs on both alike.
const ROUNDS: u64 = 4;

fn child(args: &str) {
    let parts: Vec<&str> = args.split(',').collect();
    let (endpoint, hz, low_latency) = (parts[0], parts[1].parse::<u32>().unwrap(), parts[2] == "1");
    let echo = parts[3];
    let period = Duration::from_secs(1) / hz;
    let per_robot = samples().div_ceil(ROBOTS as u64 * ROUNDS);
    let zenoh = endpoints(Some("tcp/127.0.0.1:0"), Some(endpoint), low_latency);
    let mut raw = histogram();
    // One session for every raw round, connected to the echo directly, so no round waits
    // for gossip to introduce them.
    let mut raw_zenoh = zenoh.clone();
    raw_zenoh.connect = vec![endpoint.to_owned(), echo.to_owned()];
    let session = open_session(&raw_zenoh).unwrap();
    let robots = Robots::connect(&zenoh, period);
    let mut lost = 0;
    for _ in 0..ROUNDS {
        let (round, round_lost) = raw_round(&session, period, per_robot);
        raw.add(&round).unwrap();
        lost += round_lost;
        robots.round(per_robot);
    }
    let (policy, total) = robots.finish();
    println!(
        "{} {} {} {} {} {} {}",
        us(&raw, 0.5),
        us(&raw, 0.99),
        us(&policy, 0.5),
        us(&policy, 0.99),
        us(&total, 0.5),
        us(&total, 0.99),
        lost
    );
}

/// Raw ping-pong, one pinger per robot at the control rate: round trips in microseconds,
/// and how many pings got no echo within 1 s (a pinger gives up after 4 x its samples).
fn raw_round(session: &zenoh::Session, period: Duration, per_robot: u64) -> (Histogram<u64>, u64) {
    let payload = vec![0x5a_u8; 220];
    let (tx, rx) = mpsc::channel::<Duration>();
    let start_at = Instant::now() + Duration::from_millis(500);
    let pingers: Vec<_> = (0..ROBOTS)
        .map(|i| {
            let session = session.clone();
            let payload = payload.clone();
            let tx = tx.clone();
            std::thread::spawn(move || {
                let ping = session
                    .declare_publisher(format!("hcswarm/{SWARM}/ping/robot-{i}"))
                    .congestion_control(zenoh::qos::CongestionControl::Block)
                    .express(true)
                    .wait()
                    .unwrap();
                // Received as the runtime receives its actions: a callback into a channel.
                let (pong_tx, pongs) = mpsc::channel::<u64>();
                let _pong = session
                    .declare_subscriber(format!("hcswarm/{SWARM}/pong/robot-{i}"))
                    .callback(move |sample| {
                        let bytes = sample.payload().to_bytes();
                        let seq = u64::from_le_bytes(bytes[..8].try_into().unwrap());
                        let _ = pong_tx.send(seq);
                    })
                    .wait()
                    .unwrap();
                while !ping.matching_status().wait().unwrap().matching() {
                    std::thread::sleep(Duration::from_millis(10));
                }
                // Robots tick out of phase, spread over the period, as the runtimes below.
                let mut next = start_at + period * i as u32 / ROBOTS as u32;
                let (mut got, mut lost) = (0, 0);
                let mut payload = payload;
                for seq in 0u64..4 * (per_robot + 5) {
                    if got >= per_robot + 5 {
                        break;
                    }
                    std::thread::sleep(next.saturating_duration_since(Instant::now()));
                    next += period;
                    payload[..8].copy_from_slice(&seq.to_le_bytes());
                    let t = Instant::now();
                    ping.put(payload.clone()).wait().unwrap();
                    // Wait for this ping's echo; an echo of an earlier one is not it.
                    let deadline = t + Duration::from_secs(1);
                    let answered = loop {
                        match pongs.recv_timeout(deadline.saturating_duration_since(Instant::now()))
                        {
                            Ok(s) if s == seq => break true,
                            Ok(_) => continue,
                            Err(_) => break false,
                        }
                    };
                    if answered {
                        got += 1;
                        if got > 5 {
                            tx.send(t.elapsed()).unwrap();
                        }
                    } else {
                        lost += 1;
                    }
                }
                lost
            })
        })
        .collect();
    drop(tx);
    let mut raw = histogram();
    for d in rx {
        record(&mut raw, d);
    }
    let lost = pingers.into_iter().map(|p| p.join().unwrap()).sum();
    (raw, lost)
}

/// The ten runtimes, connected once for every round (no round pays for connecting), run
/// one phase per round.
struct Robots {
    threads: Vec<std::thread::JoinHandle<(Histogram<u64>, Histogram<u64>)>>,
    stop: Arc<AtomicBool>,
    ticks: Arc<std::sync::atomic::AtomicU64>,
    start_at: Arc<std::sync::Mutex<Instant>>,
    go: Arc<std::sync::Barrier>,
    done: Arc<std::sync::Barrier>,
}

impl Robots {
    fn connect(zenoh: &ZenohEndpoints, period: Duration) -> Self {
        let task = TaskConfig::new(Task::Navigation, ROBOTS);
        let env = Env::new(task.clone(), 1).unwrap();
        let stop = Arc::new(AtomicBool::new(true));
        let ticks = Arc::new(std::sync::atomic::AtomicU64::new(0));
        let start_at = Arc::new(std::sync::Mutex::new(Instant::now()));
        let go = Arc::new(std::sync::Barrier::new(ROBOTS + 1));
        let done = Arc::new(std::sync::Barrier::new(ROBOTS + 1));
        let threads = (0..ROBOTS)
            .map(|i| {
                let robot = format!("robot-{i}");
                let mut config = RuntimeConfig::new(SWARM, &robot, task.clone(), zenoh.clone());
                config.action_deadline = period;
                let mut adapter = ClockAdapter {
                    percept: env.percept(i),
                    period,
                    next: Instant::now(),
                    seq: 0,
                    ticks: ticks.clone(),
                };
                let (stop, start_at) = (stop.clone(), start_at.clone());
                let (go, done) = (go.clone(), done.clone());
                std::thread::spawn(move || {
                    let mut runtime = Runtime::connect(config).unwrap();
                    for _ in 0..ROUNDS {
                        go.wait();
                        // Out of phase, spread over the period, as the raw pingers.
                        adapter.next =
                            *start_at.lock().unwrap() + period * i as u32 / ROBOTS as u32;
                        runtime.run(&mut adapter, &stop).unwrap();
                        done.wait();
                    }
                    let l = runtime.latencies();
                    (
                        l.histogram(Stage::Policy).clone(),
                        l.histogram(Stage::Total).clone(),
                    )
                })
            })
            .collect();
        Self {
            threads,
            stop,
            ticks,
            start_at,
            go,
            done,
        }
    }

    /// One phase: every robot ticks `per_robot` (+ 10) times.
    fn round(&self, per_robot: u64) {
        self.ticks.store(0, Ordering::Relaxed);
        *self.start_at.lock().unwrap() = Instant::now() + Duration::from_millis(500);
        self.stop.store(false, Ordering::Relaxed);
        self.go.wait();
        while self.ticks.load(Ordering::Relaxed) < (per_robot + 10) * ROBOTS as u64 {
            std::thread::sleep(Duration::from_millis(20));
        }
        self.stop.store(true, Ordering::Relaxed);
        self.done.wait();
    }

    /// Every round's policy and total stages.
    fn finish(self) -> (Histogram<u64>, Histogram<u64>) {
        let (mut policy, mut total) = (histogram(), histogram());
        for r in self.threads {
            let (p, t) = r.join().unwrap();
            policy.add(&p).unwrap();
            total.add(&t).unwrap();
        }
        (policy, total)
    }
}
