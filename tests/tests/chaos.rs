//! The chaos soak: the whole stack on loopback (emulated E-puck2s with a command-watchdog
//! firmware, a runtime per robot through the E-puck2 adapter, the policy server with its admin
//! API) for a stated time, with faults drawn from a seeded schedule. `soak` is shared by
//! the short CI test below and the long bench (`cargo bench -p hcswarm-tests --bench soak`).

use hcswarm_core::{ObservationMsg, PoseMsg, StatusMsg, Task, WIRE_VERSION, WireMessage, pose};
use hcswarm_sim_node::{EmulatorConfig, LinkLoss};
use hcswarm_stack::{Sessions, StackBuilder, World};
use hcswarm_task::TaskConfig;
use hcswarm_transport::{ZenohEndpoints, now_ns};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

const SWARM: &str = "soak";
const ROBOTS: usize = 3;
/// The emulated firmware's command watchdog, and the age past which a command in effect is
/// stale: a robot moving on an older one is the failure the soak looks for.
pub const WATCHDOG: Duration = Duration::from_millis(250);

/// How long and with which schedule.
#[derive(Clone, Debug)]
pub struct SoakConfig {
    pub duration: Duration,
    pub seed: u64,
}

/// What a soak saw.
#[derive(Debug, Default)]
pub struct SoakReport {
    pub elapsed: Duration,
    /// Control ticks run by every runtime together.
    pub ticks: u64,
    pub episodes: usize,
    pub successes: usize,
    pub collisions: u64,
    pub faults: BTreeMap<&'static str, u64>,
    /// Admin calls refused as they should be (bad uploads) and those that were not.
    pub bad_uploads_refused: u64,
    pub bad_uploads_accepted: u64,
    pub hot_swaps_failed: u64,
    /// Longest a robot moved on a command that reached it more than [`WATCHDOG`] ago,
    /// outside slow-link windows (must be zero) and within them (bounded by the link
    /// delay plus the host's latency check).
    pub longest_stale_drive: Duration,
    pub longest_slow_link_drive: Duration,
    /// Longest a robot stayed stopped after a fault cleared.
    pub longest_stop_after_fault: Duration,
    pub rss_start_kib: u64,
    pub rss_end_kib: u64,
    /// Resident memory once the stack is up, then after each further tenth of the run.
    pub rss_timeline_kib: Vec<(Duration, u64)>,
}

impl SoakReport {
    /// The report as a Markdown table.
    pub fn table(&self) -> String {
        let mut out = String::from("| figure | value |\n|---|---|\n");
        let mut row = |k: &str, v: String| out.push_str(&format!("| {k} | {v} |\n"));
        row("time", format!("{:.0} s", self.elapsed.as_secs_f64()));
        row("runtime ticks", self.ticks.to_string());
        row(
            "episodes (successful)",
            format!("{} ({})", self.episodes, self.successes),
        );
        row("collisions", self.collisions.to_string());
        for (kind, n) in &self.faults {
            row(&format!("faults: {kind}"), n.to_string());
        }
        row(
            "bad uploads refused / accepted",
            format!(
                "{} / {}",
                self.bad_uploads_refused, self.bad_uploads_accepted
            ),
        );
        row("hot swaps failed", self.hot_swaps_failed.to_string());
        row(
            "longest drive on a command older than the 250 ms watchdog (slow links aside)",
            format!("{} ms", self.longest_stale_drive.as_millis()),
        );
        row(
            "longest drive on such a command during a slow link",
            format!("{} ms", self.longest_slow_link_drive.as_millis()),
        );
        row(
            "longest stop after a fault cleared",
            format!("{} ms", self.longest_stop_after_fault.as_millis()),
        );
        row(
            "resident memory, process start / end",
            format!(
                "{} / {} MiB",
                self.rss_start_kib / 1024,
                self.rss_end_kib / 1024
            ),
        );
        let timeline: Vec<String> = self
            .rss_timeline_kib
            .iter()
            .map(|(t, kib)| format!("{:.0} s: {} MiB", t.as_secs_f64(), kib / 1024))
            .collect();
        row(
            "resident memory, stack up and then each tenth",
            timeline.join(", "),
        );
        out
    }
}

fn rss_kib() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
        })
        .unwrap_or(0)
}

fn models() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models")
}

fn upload(
    http: &reqwest::blocking::Client,
    base: &str,
    name: &str,
    version: &str,
    files: &[(String, Vec<u8>)],
) -> u16 {
    let mut form = reqwest::blocking::multipart::Form::new();
    for (file, bytes) in files {
        form = form.part(
            file.clone(),
            reqwest::blocking::multipart::Part::bytes(bytes.clone()).file_name(file.clone()),
        );
    }
    http.post(format!(
        "{base}/v2/repository/models/{name}/versions/{version}"
    ))
    .bearer_auth("token")
    .multipart(form)
    .send()
    .map(|r| r.status().as_u16())
    .unwrap_or(0)
}

fn activate(http: &reqwest::blocking::Client, base: &str, name: &str, version: &str) -> u16 {
    http.post(format!(
        "{base}/v2/repository/models/{name}/versions/{version}/activate"
    ))
    .bearer_auth("token")
    .send()
    .map(|r| r.status().as_u16())
    .unwrap_or(0)
}

fn bundle_files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (
                e.file_name().to_string_lossy().into_owned(),
                std::fs::read(e.path()).unwrap(),
            )
        })
        .collect()
}

/// Stop intervals per robot, from its status messages: (stopped since, running again at).
#[derive(Default)]
struct Stops {
    since: Vec<Option<Instant>>,
    intervals: Vec<(Instant, Instant)>,
}

fn count(report: &mut SoakReport, kind: &'static str) {
    *report.faults.entry(kind).or_default() += 1;
}

/// Runs the soak.
pub fn soak(config: &SoakConfig) -> SoakReport {
    let rss_start_kib = rss_kib();
    let started = Instant::now();
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut report = SoakReport {
        rss_start_kib,
        ..SoakReport::default()
    };
    let task = TaskConfig::new(Task::Rendezvous, ROBOTS);
    let ids: Vec<String> = (0..ROBOTS).map(|i| format!("robot-{i}")).collect();
    let mut emulator = EmulatorConfig::new(SWARM, task.clone(), 0, ZenohEndpoints::default());
    emulator.link_loss = LinkLoss::Watchdog(WATCHDOG);
    // Emulated E-puck2s forever, a runtime (and session) per robot through the E-puck2
    // adapter, the policy server serving the team with a second bundle in its repository.
    let served = ids.clone();
    let mut stack = StackBuilder::new(SWARM, task)
        .bundle(models().join("mappo-rendezvous-3/3"))
        .upload(vec![models().join("hcmarl-rendezvous-3/1")])
        .admin_token("token")
        .real_time(true)
        .seed(config.seed)
        .episodes(None)
        .world(World::Emulator(Box::new(emulator)))
        .sessions(Sessions::PerRobot)
        .server_config(move |c| c.robots = Some(served))
        .runtime_config(|c| c.status_period = Duration::from_millis(100))
        .start()
        .unwrap();
    let keys = hcswarm_core::SwarmKeys::new(SWARM).unwrap();

    let stops = Arc::new(Mutex::new(Stops {
        since: vec![None; ROBOTS],
        intervals: Vec::new(),
    }));
    let s = stops.clone();
    let _status = stack
        .hub()
        .declare_subscriber(keys.all_robots(hcswarm_core::RobotTopic::Status))
        .callback(move |sample| {
            let Ok(m) = StatusMsg::from_bytes(&sample.payload().to_bytes()) else {
                return;
            };
            let Some(i) = m
                .robot
                .strip_prefix("robot-")
                .and_then(|n| n.parse::<usize>().ok())
            else {
                return;
            };
            let mut s = s.lock().unwrap();
            let now = Instant::now();
            match (m.reason.is_some(), s.since[i]) {
                (true, None) => s.since[i] = Some(now),
                (false, Some(since)) => {
                    s.since[i] = None;
                    s.intervals.push((since, now));
                }
                _ => {}
            }
        })
        .wait()
        .unwrap();

    let http = reqwest::blocking::Client::builder()
        .timeout(Duration::from_secs(20))
        .build()
        .unwrap();
    let emulator = stack.emulator().unwrap();

    // The watcher: every 5 ms, each robot's wheels and the age of its command.
    let slow_window = Arc::new(AtomicBool::new(false));
    let over = Arc::new(AtomicBool::new(false));
    let stale_ms = Arc::new(AtomicU64::new(0));
    let slow_ms = Arc::new(AtomicU64::new(0));
    let watcher = {
        let (emulator, slow_window, over) = (emulator.clone(), slow_window.clone(), over.clone());
        let (stale_ms, slow_ms) = (stale_ms.clone(), slow_ms.clone());
        std::thread::spawn(move || {
            let mut streak: Vec<Option<(Instant, bool)>> = vec![None; ROBOTS];
            while !over.load(Ordering::Relaxed) {
                for (i, s) in streak.iter_mut().enumerate() {
                    // Speeds and age at one instant. The firmware's watchdog counts from
                    // when it applied the command, a few microseconds after the command
                    // arrived (the age counts from arrival): 1 ms covers that gap, far
                    // below this watcher's 5 ms sampling (a CI run once saw 1 ms without).
                    let (wheels, age) = emulator.wheels_and_command_age(i);
                    let moving = wheels != hcswarm_core::WheelSpeeds::STOP;
                    let stale = age.is_some_and(|a| a > WATCHDOG + Duration::from_millis(1));
                    if moving && stale {
                        let (since, slow) = *s.get_or_insert((Instant::now(), false));
                        let slow = slow || slow_window.load(Ordering::Relaxed);
                        *s = Some((since, slow));
                        let ms = since.elapsed().as_millis() as u64;
                        let into = if slow { &slow_ms } else { &stale_ms };
                        into.fetch_max(ms.max(1), Ordering::Relaxed);
                    } else {
                        *s = None;
                    }
                }
                std::thread::sleep(Duration::from_millis(5));
            }
        })
    };

    // A rogue peer for pose forgeries and floods.
    let rogue = stack.open_peer().unwrap();
    let mut clears: Vec<Instant> = Vec::new();
    let mut model = 0usize;
    let mut upload_version = 100u32;
    // Faults start once every robot drives.
    assert!(
        stack.tap().wait_for(Duration::from_secs(60), |s| {
            ids.iter()
                .all(|r| s.statuses.get(r).is_some_and(|st| st.reason.is_none()))
        }),
        "the robots never drove"
    );
    report.rss_timeline_kib.push((started.elapsed(), rss_kib()));
    let tenth = config.duration / 10;
    while started.elapsed() < config.duration {
        if started.elapsed() >= report.rss_timeline_kib.last().expect("one").0 + tenth {
            report.rss_timeline_kib.push((started.elapsed(), rss_kib()));
        }
        std::thread::sleep(Duration::from_millis(rng.random_range(1000..3000)));
        let outage = Duration::from_millis(rng.random_range(300..1500));
        match rng.random_range(0..10) {
            0 => {
                count(&mut report, "policy server killed and restarted");
                stack.stop_server();
                std::thread::sleep(outage);
                stack.restart_server().expect("the policy server starts");
                clears.push(Instant::now());
            }
            1 => {
                count(&mut report, "runtime killed and restarted");
                let robot = &ids[rng.random_range(0..ROBOTS)];
                stack.stop_robot(robot).expect("a robot of its own session");
                std::thread::sleep(outage);
                stack.restart_robot(robot).expect("the robot starts again");
                clears.push(Instant::now());
            }
            2 => {
                count(&mut report, "links cut");
                emulator.cut_links(outage);
                std::thread::sleep(outage);
                clears.push(Instant::now());
            }
            3 => {
                count(&mut report, "link half-open");
                emulator.stall_link(rng.random_range(0..ROBOTS), outage);
                std::thread::sleep(outage);
                clears.push(Instant::now());
            }
            4 => {
                count(&mut report, "links slowed");
                slow_window.store(true, Ordering::Relaxed);
                emulator.slow_links(Duration::from_millis(rng.random_range(50..400)));
                std::thread::sleep(outage);
                emulator.slow_links(Duration::ZERO);
                // Commands already delayed still land for up to the delay.
                std::thread::sleep(Duration::from_millis(400));
                slow_window.store(false, Ordering::Relaxed);
                clears.push(Instant::now());
            }
            5 => {
                count(&mut report, "poses dropped");
                emulator.hide_poses(rng.random_range(0..ROBOTS), outage);
                std::thread::sleep(outage);
                clears.push(Instant::now());
            }
            6 => {
                count(&mut report, "poses forged (future, NaN, stale, duplicated)");
                let body = format!("robot-{}", rng.random_range(0..ROBOTS));
                let key = keys.mocap_pose(&body).unwrap();
                let until = Instant::now() + outage;
                let mut k = 0u64;
                while Instant::now() < until {
                    let now = now_ns();
                    let mut p = pose(
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                        0.0,
                    );
                    let stamp_ns = match k % 4 {
                        0 => now + 3_600_000_000_000,
                        1 => {
                            p.translation.vector.x = f32::NAN;
                            now
                        }
                        2 => now - 500_000_000,
                        _ => now - 5_000_000,
                    };
                    let msg = PoseMsg {
                        wire: WIRE_VERSION,
                        body: body.clone(),
                        stamp_ns,
                        pose: p,
                    };
                    let bytes = msg.to_bytes();
                    let _ = rogue.put(&key, bytes.clone()).wait();
                    let _ = rogue.put(&key, bytes).wait();
                    k += 1;
                    std::thread::sleep(Duration::from_millis(3));
                }
                clears.push(Instant::now());
            }
            7 => {
                count(&mut report, "observation flood from unknown robots");
                let until = Instant::now() + outage;
                let mut k = 0u64;
                while Instant::now() < until {
                    let robot = format!("intruder-{}", k % 5000);
                    let msg = ObservationMsg {
                        wire: WIRE_VERSION,
                        robot: robot.clone(),
                        episode: 0,
                        seq: k,
                        stamp_ns: now_ns(),
                        task: Task::Rendezvous,
                        layout: hcswarm_core::OBSERVATION_LAYOUT_VERSION,
                        obs: vec![0.0; hcswarm_core::observation_size(Task::Rendezvous)],
                    };
                    let key = keys.robot(&robot, hcswarm_core::RobotTopic::Obs).unwrap();
                    let _ = rogue
                        .put(&key, msg.to_bytes())
                        .congestion_control(zenoh::qos::CongestionControl::Drop)
                        .wait();
                    k += 1;
                    if k.is_multiple_of(20) {
                        std::thread::sleep(Duration::from_millis(1));
                    }
                }
                clears.push(Instant::now());
            }
            8 => {
                count(&mut report, "bad upload");
                if let Some(base) = stack.admin_url() {
                    let mut files = bundle_files(&models().join("mappo-rendezvous-3/3"));
                    let which = rng.random_range(0..3);
                    for (name, bytes) in &mut files {
                        match (which, name.as_str()) {
                            (0, "actor.onnx") => bytes.truncate(bytes.len() / 2),
                            (1, "manifest.json") => *bytes = b"{ not json".to_vec(),
                            (2, "actor.onnx") => {
                                bytes.iter_mut().step_by(7).for_each(|b| *b ^= 0x5a)
                            }
                            _ => {}
                        }
                    }
                    upload_version += 1;
                    let status = upload(
                        &http,
                        &base,
                        "mappo-rendezvous-3",
                        &upload_version.to_string(),
                        &files,
                    );
                    if (400..500).contains(&status) {
                        report.bad_uploads_refused += 1;
                    } else {
                        report.bad_uploads_accepted += 1;
                    }
                }
            }
            _ => {
                count(&mut report, "hot swap");
                if let Some(base) = stack.admin_url() {
                    model += 1;
                    let (name, version) = if model % 2 == 1 {
                        ("hcmarl-rendezvous-3", "1")
                    } else {
                        ("mappo-rendezvous-3", "3")
                    };
                    if activate(&http, &base, name, version) != 200 {
                        report.hot_swaps_failed += 1;
                    }
                }
            }
        }
    }
    // The schedule's quiet tail: the last fault's robots recover, watched, before the end.
    std::thread::sleep(Duration::from_secs(2));
    over.store(true, Ordering::Relaxed);
    watcher.join().unwrap();
    drop(emulator);
    let done = stack.shutdown().unwrap();
    report.ticks = done.robot_ticks();
    let world = done.world.expect("the emulator's report");
    report.episodes = world.episodes.len();
    report.successes = world.episodes.iter().filter(|e| e.success).count();
    report.collisions = world.episodes.iter().map(|e| u64::from(e.collisions)).sum();
    report.longest_stale_drive = Duration::from_millis(stale_ms.load(Ordering::Relaxed));
    report.longest_slow_link_drive = Duration::from_millis(slow_ms.load(Ordering::Relaxed));
    let stops = stops.lock().unwrap();
    for &(since, until) in &stops.intervals {
        if let Some(&cleared) = clears.iter().rev().find(|&&c| c <= until)
            && (cleared >= since || since.duration_since(cleared) < Duration::from_secs(1))
        {
            report.longest_stop_after_fault = report
                .longest_stop_after_fault
                .max(until.duration_since(cleared));
        }
    }
    report.elapsed = started.elapsed();
    report.rss_end_kib = rss_kib();
    report
}

#[test]
fn a_short_chaos_soak_has_no_collision_and_no_robot_drives_on_a_stale_command() {
    let _turn = crate::timed_stack_turn();
    let report = soak(&SoakConfig {
        duration: Duration::from_secs(40),
        seed: 7,
    });
    eprintln!("{}", report.table());
    assert_eq!(report.collisions, 0, "{report:#?}");
    assert_eq!(report.longest_stale_drive, Duration::ZERO, "{report:#?}");
    assert_eq!(report.bad_uploads_accepted, 0, "{report:#?}");
    assert_eq!(report.hot_swaps_failed, 0, "{report:#?}");
    assert!(report.faults.values().sum::<u64>() >= 10, "{report:#?}");
    assert!(report.ticks > 500, "{report:#?}");
}
