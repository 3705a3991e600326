//! Emulated E-puck2s in closed loop: the emulator speaks the firmware's Wi-Fi protocol over
//! the simulator's dynamics and publishes motion-capture poses; each robot's runtime drives
//! its robot through the E-puck2 adapter (TCP) with its percept assembled from the pose
//! topic, every robot's runtime in one process over one Zenoh session (one host driving
//! the team, one Wi-Fi link per robot), the policy server serves the bundled Rendezvous
//! model. Real time, 10 Hz. Faults:
//! a Wi-Fi cut; a lost track and a capture topic full of forged, broken and stale poses.

use hcswarm_adapters::epuck::{EpuckAdapter, EpuckConfig, LinkConfig};
use hcswarm_adapters::{AdapterError, PoseCounts, RobotAdapter, Sensed};
use hcswarm_core::{PoseMsg, SimStateMsg, Task, WIRE_VERSION, WheelSpeeds, WireMessage, pose};
use hcswarm_runtime::RuntimeReport;
use hcswarm_sim_node::{EmulatorConfig, EpuckEmulator, LinkLoss, SimNodeReport};
use hcswarm_stack::{Sessions, StackBuilder, World};
use hcswarm_task::TaskConfig;
use hcswarm_transport::ZenohEndpoints;
use hcswarm_transport::loopback::wait_until;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

const SWARM: &str = "epuck";

/// What one robot's thread returns: its report, the link's connection count, and what
/// became of the poses its adapter saw.
type RobotRun = (RuntimeReport, u64, PoseCounts);

/// Three emulated E-pucks on Rendezvous with the bundled model, each with its runtime and
/// adapter; `during` runs once the world ticks (with the emulator, a hub session to publish
/// on, the newest simulator step and a flag set when the episode is over).
fn run_emulated(
    during: impl FnOnce(&EpuckEmulator, &zenoh::Session, &AtomicU32, Arc<AtomicBool>),
) -> (SimNodeReport, Vec<RobotRun>) {
    run_emulated_with(|_| {}, during)
}

/// What a robot's E-puck2 adapter had seen when the runtime last stopped it.
type AdapterCounts = Arc<Mutex<BTreeMap<String, (u64, PoseCounts)>>>;

/// The E-puck2 adapter, noting its link's connections and its pose counts whenever the
/// runtime stops the robot (last: at the shutdown).
struct Counted {
    robot: String,
    inner: EpuckAdapter,
    counts: AdapterCounts,
}

impl RobotAdapter for Counted {
    fn sense(&mut self, timeout: Duration) -> Result<Option<Sensed>, AdapterError> {
        self.inner.sense(timeout)
    }
    fn actuate(&mut self, sensed: &Sensed, wheels: WheelSpeeds) -> Result<(), AdapterError> {
        self.inner.actuate(sensed, wheels)
    }
    fn stop(&mut self) {
        self.inner.stop();
        let seen = (self.inner.link().connections(), self.inner.pose_counts());
        self.counts.lock().unwrap().insert(self.robot.clone(), seen);
    }
    fn dropped(&self) -> u64 {
        self.inner.dropped()
    }
}

/// [`run_emulated`] with the emulator's configuration adjusted first.
fn run_emulated_with(
    adjust: impl FnOnce(&mut EmulatorConfig),
    during: impl FnOnce(&EpuckEmulator, &zenoh::Session, &AtomicU32, Arc<AtomicBool>),
) -> (SimNodeReport, Vec<RobotRun>) {
    let task = TaskConfig::new(Task::Rendezvous, 3);
    let mut emulator = EmulatorConfig::new(SWARM, task.clone(), 0, ZenohEndpoints::default());
    adjust(&mut emulator);
    let counts: AdapterCounts = Arc::default();
    let noted = counts.clone();
    // One host drives every robot: one Zenoh session, one Wi-Fi link (and thread) per robot.
    let mut stack = StackBuilder::new(SWARM, task)
        .bundle(Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/mappo-rendezvous-3/3"))
        .real_time(true)
        .seed(11)
        .world(World::Emulator(Box::new(emulator)))
        .sessions(Sessions::Shared)
        .adapter(move |cx| {
            let address = cx.emulator.expect("the emulator's port").to_string();
            let inner = EpuckAdapter::new(
                cx.session,
                SWARM,
                &cx.config.robot,
                &cx.config.task,
                &EpuckConfig::new(&address),
            )
            .map_err(|e| e.to_string())?;
            Ok(Box::new(Counted {
                robot: cx.config.robot.clone(),
                inner,
                counts: noted.clone(),
            }))
        })
        .start()
        .unwrap();
    let keys = hcswarm_core::SwarmKeys::new(SWARM).unwrap();
    let step = Arc::new(AtomicU32::new(0));
    let s = step.clone();
    let _state = stack
        .hub()
        .declare_subscriber(keys.sim("state").unwrap())
        .callback(move |sample| {
            if let Ok(m) = SimStateMsg::from_bytes(&sample.payload().to_bytes()) {
                s.fetch_max(m.step, Ordering::Relaxed);
            }
        })
        .wait()
        .unwrap();
    assert!(
        wait_until(Duration::from_secs(60), || step.load(Ordering::Relaxed)
            >= 2),
        "the emulator never ticked"
    );
    let over = Arc::new(AtomicBool::new(false));
    let emulator = stack.emulator().unwrap();
    during(&emulator, stack.hub(), &step, over.clone());
    drop(emulator);
    let report = stack.wait_world().unwrap();
    over.store(true, Ordering::Relaxed);
    let outcomes = stack.shutdown().unwrap().robots;
    let counts = counts.lock().unwrap();
    let robots = outcomes
        .into_iter()
        .map(|o| {
            let (connections, poses) = counts[&o.robot];
            (o.result.unwrap(), connections, poses)
        })
        .collect();
    (report, robots)
}

#[test]
fn emulated_epucks_rendezvous_through_wifi_and_motion_capture_and_survive_a_wifi_drop() {
    // Wi-Fi lost for half a second two ticks in: every robot stops, reconnects and carries on.
    let (report, robots) = run_emulated(|emulator, _, _, _| {
        emulator.cut_links(Duration::from_millis(500));
    });
    let episode = &report.episodes[0];
    assert!(episode.success, "{episode:?}");
    assert_eq!(episode.collisions, 0, "{episode:?}");
    for (r, connections, _) in &robots {
        assert!(*connections >= 2, "reconnected after the outage: {r:?}");
        assert!(r.sense_failures >= 2, "the outage held the robot: {r:?}");
        assert!(r.ticks > r.stopped_ticks, "{r:?}");
    }
}

#[test]
fn robots_never_drive_on_forged_broken_or_stale_poses() {
    // The whole episode long, a rogue peer floods robot-0's pose key with poses at a false
    // place stamped an hour ahead, poses with one NaN component, poses whose rotation is not
    // unit length, and real-looking poses stamped 10 s ago; and the capture system loses
    // robot-1 for a second. Robot-1 must be stopped while it has no fix; robot-0 must keep
    // driving on its real poses; the team must still gather without a collision.
    let hidden = Duration::from_millis(1000);
    let mut driving_while_lost: Vec<WheelSpeeds> = Vec::new();
    let mut samples = 0;
    let (report, robots) = run_emulated(|emulator, hub, _, over| {
        let hub = hub.clone();
        let key = hcswarm_core::SwarmKeys::new(SWARM)
            .unwrap()
            .mocap_pose("robot-0")
            .unwrap();
        std::thread::spawn(move || {
            let mut k = 0u64;
            while !over.load(Ordering::Relaxed) {
                let now = hcswarm_transport::now_ns();
                let mut p = pose(1.2, 1.2, 0.0);
                let stamp_ns = match k % 4 {
                    0 => now + 3_600_000_000_000,
                    1 => {
                        p.translation.vector.y = f32::NAN;
                        now
                    }
                    2 => {
                        p.rotation = hcswarm_core::UnitComplex::from_cos_sin_unchecked(0.9, 0.9);
                        now
                    }
                    _ => now - 10_000_000_000,
                };
                let msg = PoseMsg {
                    wire: WIRE_VERSION,
                    body: "robot-0".into(),
                    stamp_ns,
                    pose: p,
                };
                let _ = hub.put(&key, msg.to_bytes()).wait();
                k += 1;
                std::thread::sleep(Duration::from_millis(5));
            }
        });
        emulator.hide_poses(1, hidden);
        let lost = Instant::now();
        // The bound under test: the pose timeout (3 periods), one tick to see it, one to
        // send the stop; from then until the track returns, robot-1 must not move.
        std::thread::sleep(Duration::from_millis(500));
        while lost.elapsed() < hidden {
            let w = emulator.wheels(1);
            samples += 1;
            if w != WheelSpeeds::STOP {
                driving_while_lost.push(w);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    });
    assert!(samples > 20, "{samples} samples");
    assert!(
        driving_while_lost.is_empty(),
        "robot-1 drove without a fix: {driving_while_lost:?}"
    );
    let episode = &report.episodes[0];
    assert!(episode.success, "{episode:?}");
    assert_eq!(episode.collisions, 0, "{episode:?}");
    let (r0, _, poses0) = &robots[0];
    assert!(
        poses0.future > 10 && poses0.invalid > 20 && poses0.backwards + poses0.late > 10,
        "robot-0's board refused the forged poses: {poses0:?}"
    );
    assert_eq!(poses0.reanchored, 0, "{poses0:?}");
    assert!(
        r0.ticks > r0.stopped_ticks + 5,
        "robot-0 kept driving: {r0:?}"
    );
    let (r1, _, _) = &robots[1];
    assert!(
        r1.sense_failures >= 5,
        "robot-1 was held without a fix: {r1:?}"
    );
}

/// How long until `done` holds, sampling every 2 ms, or `None` after `limit`.
fn time_until(limit: Duration, done: impl Fn() -> bool) -> Option<Duration> {
    let start = Instant::now();
    while start.elapsed() < limit {
        if done() {
            return Some(start.elapsed());
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    None
}

#[test]
fn robots_stop_within_the_stated_bound_on_half_open_and_slow_links() {
    let _turn = crate::timed_stack_turn();
    // Firmware with a 250 ms command watchdog (the stock one has none: docs/runtime.md).
    // Half-open: robot-0's link stalls (nothing read or answered, the connection open) for
    // 1.5 s: the robot must stop within the watchdog, stay stopped, and drive again after.
    // Slow: every link delivers commands 400 ms late: the host sees the latency pass
    // `max_latency` (200 ms) at its next tick and sends stops, which arrive one delay later,
    // so every robot must stop within max_latency + two control periods (the first late
    // command goes out up to a period after the onset, the host sees it late at a tick) +
    // the delay, and stay stopped (the
    // last motion commands sent before the host noticed still arrive, one delay late).
    let watchdog = Duration::from_millis(250);
    let delay = Duration::from_millis(400);
    let max_latency = LinkConfig::new("-").max_latency;
    let period = Duration::from_millis(100);
    let mut half_open = None;
    let mut moved_while_stalled = 0;
    let mut resumed = None;
    let mut last_moved = None;
    let (_, robots) = run_emulated_with(
        |config| config.link_loss = LinkLoss::Watchdog(watchdog),
        |emulator, _, _, _| {
            let moving = |i: usize| emulator.wheels(i) != WheelSpeeds::STOP;
            assert!(
                time_until(Duration::from_secs(5), || moving(0)).is_some(),
                "robot-0 never drove"
            );
            let stall = Duration::from_millis(1500);
            emulator.stall_link(0, stall);
            let stalled = Instant::now();
            half_open = time_until(Duration::from_secs(2), || !moving(0));
            while stalled.elapsed() < stall - Duration::from_millis(50) {
                moved_while_stalled += usize::from(moving(0));
                std::thread::sleep(Duration::from_millis(5));
            }
            resumed = time_until(Duration::from_secs(5), || moving(0));

            assert!(
                time_until(Duration::from_secs(5), || (0..3).any(moving)).is_some(),
                "no robot drove after the stall"
            );
            emulator.slow_links(delay);
            let slowed = Instant::now();
            // The motion commands sent before the host noticed still arrive, late; the
            // last of them is followed by the host's stops.
            while slowed.elapsed() < Duration::from_millis(1500) {
                if (0..3).any(moving) {
                    last_moved = Some(slowed.elapsed());
                }
                std::thread::sleep(Duration::from_millis(2));
            }
            emulator.slow_links(Duration::ZERO);
        },
    );
    eprintln!(
        "half-open: stopped after {half_open:?}, resumed {resumed:?} after the stall; slow link: last moved {last_moved:?} after the onset"
    );
    let half_open = half_open.expect("robot-0 stopped on its half-open link");
    assert!(
        half_open <= watchdog + Duration::from_millis(50),
        "half-open stop after {half_open:?} (watchdog {watchdog:?})"
    );
    assert_eq!(
        moved_while_stalled, 0,
        "robot-0 moved while its link was stalled"
    );
    assert!(resumed.is_some(), "robot-0 drove again after the stall");
    let last_moved = last_moved.expect("the robots were driving when the links slowed");
    let bound = max_latency + 2 * period + delay + Duration::from_millis(100);
    assert!(
        last_moved <= bound,
        "a robot moved {last_moved:?} after the links slowed, bound {bound:?}"
    );
    for (r, _, _) in &robots {
        assert!(r.sense_failures > 0, "the host saw the slow link: {r:?}");
    }
}
