//! Many robots in one process: forty runtimes over one Zenoh session (a team large enough
//! for the grown arena and the simulator's grid), the simulator node in lock-step and the
//! policy server. The robots are stepped by the fleet's shared workers, but for one whose
//! adapter cannot wake a worker (it gets a thread of its own). One robot's control loop
//! panics mid-episode on a shared worker: it alone stops; every other robot acts on every
//! tick but, on the faulty robot's worker, the one the panic's report takes.

use hcswarm_adapters::{AdapterError, RobotAdapter, Sensed, SimAdapter};
use hcswarm_core::{Task, WheelSpeeds};
use hcswarm_sim_node::StepMode;
use hcswarm_stack::{Sessions, StackBuilder};
use hcswarm_task::TaskConfig;
use std::path::Path;
use std::time::Duration;

const SWARM: &str = "fleet";
const ROBOTS: usize = 40;
const TICKS: u32 = 40;
const FAULTY: &str = "robot-5";
const FAULT_AT_TICK: u64 = 10;
const THREADED: &str = "robot-7";

/// A simulated robot whose control loop panics on its tenth percept.
struct Faulty {
    inner: SimAdapter,
    sensed: u64,
}

impl RobotAdapter for Faulty {
    fn sense(&mut self, timeout: Duration) -> Result<Option<Sensed>, AdapterError> {
        let sensed = self.inner.sense(timeout)?;
        if sensed.is_some() {
            self.sensed += 1;
            assert!(self.sensed < FAULT_AT_TICK, "the injected fault");
        }
        Ok(sensed)
    }
    fn actuate(&mut self, sensed: &Sensed, wheels: WheelSpeeds) -> Result<(), AdapterError> {
        self.inner.actuate(sensed, wheels)
    }
    fn stop(&mut self) {
        self.inner.stop()
    }
    fn set_waker(&mut self, waker: hcswarm_adapters::Waker) -> bool {
        self.inner.set_waker(waker)
    }
}

/// A simulated robot whose adapter cannot wake a shared worker.
struct Threaded(SimAdapter);

impl RobotAdapter for Threaded {
    fn sense(&mut self, timeout: Duration) -> Result<Option<Sensed>, AdapterError> {
        self.0.sense(timeout)
    }
    fn actuate(&mut self, sensed: &Sensed, wheels: WheelSpeeds) -> Result<(), AdapterError> {
        self.0.actuate(sensed, wheels)
    }
    fn stop(&mut self) {
        self.0.stop()
    }
}

#[test]
fn forty_robots_share_a_session_and_one_robots_fault_stops_it_alone() {
    // The injected panic's report resolves a backtrace when RUST_BACKTRACE is set; the first
    // resolution loads the test binary's debug info (seconds on a loaded machine) while the
    // panicking worker's other robots wait. Resolve one now, so the fault costs them at most
    // the one tick the report itself takes.
    let _ = std::backtrace::Backtrace::force_capture().to_string();
    let mut task = TaskConfig::new(Task::Rendezvous, ROBOTS);
    assert!(
        task.arena_half_extent_m > 1.5,
        "a team of {ROBOTS} gets a larger arena"
    );
    task.episode_limit = TICKS;
    let mut stack = StackBuilder::new(SWARM, task)
        .bundle(Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/mappo-rendezvous-3/3"))
        .seed(3)
        .sessions(Sessions::Shared)
        .sim_config(|node| {
            node.mode = StepMode::LockStep {
                timeout: Duration::from_millis(300),
            }
        })
        .adapter(|cx| {
            let inner =
                SimAdapter::with_express(cx.session, SWARM, &cx.config.robot, cx.config.express)
                    .map_err(|e| e.to_string())?;
            Ok(match cx.config.robot.as_str() {
                FAULTY => Box::new(Faulty { inner, sensed: 0 }) as Box<dyn RobotAdapter>,
                THREADED => Box::new(Threaded(inner)),
                _ => Box::new(inner),
            })
        })
        .start()
        .unwrap();
    let report = stack.wait_world().unwrap();
    let outcomes = stack.shutdown().unwrap().robots;

    let steps = u64::from(report.episodes[0].steps);
    assert_eq!(steps, u64::from(TICKS), "the episode runs to its limit");
    assert_eq!(report.episodes[0].collisions, 0);
    assert_eq!(outcomes.len(), ROBOTS);
    for outcome in &outcomes {
        match &outcome.result {
            Err(e) if outcome.robot == FAULTY => {
                assert!(e.contains("panicked"), "{e}")
            }
            Ok(r) if outcome.robot != FAULTY => {
                // The panic's report (a backtrace under RUST_BACKTRACE, seconds on a cold
                // build) holds its worker: that worker's robots may miss the tick it takes.
                assert!(
                    r.ticks + 1 >= steps,
                    "{} acted on {} of {steps} ticks",
                    outcome.robot,
                    r.ticks
                );
                assert_eq!(r.stopped_ticks, 0, "{} never stopped", outcome.robot);
            }
            other => panic!("{}: {other:?}", outcome.robot),
        }
    }
    // Only the faulty robot's commands were missing, from its fault to the end.
    assert!(
        report.late_ticks >= steps - FAULT_AT_TICK
            && report.late_ticks <= steps - FAULT_AT_TICK + 2,
        "{} late ticks",
        report.late_ticks
    );
    println!(
        "{ROBOTS} robots over one session: {steps} ticks, {} late (robot-5's from tick {FAULT_AT_TICK})",
        report.late_ticks
    );
}
