//! Many robots' control loops in one process, over one Zenoh session.
//!
//! Each robot keeps everything a runtime of its own has: its filter, deadlines, fail-safe,
//! status and report. Robots whose adapter can wake a worker when a percept arrives (the
//! simulator's) are stepped by a few shared workers, one per core: a worker steps a robot
//! when its percept or action arrives or its deadline passes ([`Runtime::poll`]), so a
//! thousand robots cost a few threads, not a thousand. Others (an E-puck2's blocking Wi-Fi
//! link) get a thread of their own. One robot's fault (an adapter that cannot start, a lost
//! link, a panic) stops that robot alone.

use crate::{Latencies, Polled, Runtime, RuntimeConfig, RuntimeReport};
use hcswarm_adapters::{RobotAdapter, Waker};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// How one robot's loop ended.
#[derive(Clone, Debug)]
pub struct FleetOutcome {
    pub robot: String,
    /// Its report, or why it could not run.
    pub result: Result<RuntimeReport, String>,
    /// Its stages' latency histograms, when it ran to the end.
    pub latencies: Option<Latencies>,
}

impl FleetOutcome {
    fn failed(robot: String, why: String) -> Self {
        tracing::error!(robot = %robot, "stopped: {why}");
        Self {
            robot,
            result: Err(why),
            latencies: None,
        }
    }
}

type Robot = (Runtime, Box<dyn RobotAdapter>);

/// Runs one runtime per config on `session` until `stop` is set, each robot's adapter made
/// by `adapter` from its runtime, once that has declared its keys (for example a
/// `SimAdapter` on the runtime's session, express as its config says: off beyond
/// [`hcswarm_transport::EXPRESS_UP_TO_ROBOTS`] robots); returns every robot's outcome in the
/// configs' order.
pub fn run_fleet<F>(
    session: &zenoh::Session,
    configs: Vec<RuntimeConfig>,
    adapter: F,
    stop: &AtomicBool,
) -> Vec<FleetOutcome>
where
    F: Fn(&Runtime) -> Result<Box<dyn RobotAdapter>, String> + Sync,
{
    let n = configs.len();
    let mut outcomes: Vec<Option<FleetOutcome>> = (0..n).map(|_| None).collect();
    let workers = std::thread::available_parallelism()
        .map_or(1, |c| c.get())
        .min(n.max(1));
    let shared: Vec<Arc<Wake>> = (0..workers).map(|_| Arc::new(Wake::default())).collect();
    let mut pooled: Vec<Vec<(usize, Robot)>> = (0..workers).map(|_| Vec::new()).collect();
    let mut own: Vec<(usize, Robot)> = Vec::new();
    let express = hcswarm_transport::express_for(n);
    for (i, mut config) in configs.into_iter().enumerate() {
        config.express &= express;
        let robot = config.robot.clone();
        let started = catch_unwind(AssertUnwindSafe(|| -> Result<Robot, String> {
            let runtime =
                Runtime::on_session(session.clone(), config).map_err(|e| e.to_string())?;
            let adapter = adapter(&runtime)?;
            Ok((runtime, adapter))
        }))
        .unwrap_or_else(|_| Err("its start panicked".to_owned()));
        match started {
            Ok((runtime, mut adapter)) => {
                let w = i % workers;
                let slot = pooled[w].len();
                let wake = shared[w].clone();
                let waker: Waker = Arc::new(move || wake.ready(slot));
                if adapter.set_waker(waker.clone()) {
                    runtime.set_waker(waker);
                    pooled[w].push((i, (runtime, adapter)));
                } else {
                    own.push((i, (runtime, adapter)));
                }
            }
            Err(why) => outcomes[i] = Some(FleetOutcome::failed(robot, why)),
        }
    }
    std::thread::scope(|scope| {
        let mut handles = Vec::new();
        for (robots, wake) in pooled.into_iter().zip(&shared) {
            if robots.is_empty() {
                continue;
            }
            handles.push(scope.spawn(move || step_shared(robots, wake, stop)));
        }
        for (i, (mut runtime, mut adapter)) in own {
            let handle = std::thread::Builder::new()
                .name(format!("runtime {}", runtime.config().robot))
                // The loop's frames are small; many robots should not reserve 2 MiB each.
                .stack_size(256 * 1024)
                .spawn_scoped(scope, move || {
                    let robot = runtime.config().robot.clone();
                    match catch_unwind(AssertUnwindSafe(|| runtime.run(adapter.as_mut(), stop))) {
                        Ok(Ok(report)) => vec![(
                            i,
                            FleetOutcome {
                                robot,
                                result: Ok(report),
                                latencies: Some(runtime.latencies().clone()),
                            },
                        )],
                        Ok(Err(e)) => vec![(i, FleetOutcome::failed(robot, e.to_string()))],
                        Err(_) => vec![(
                            i,
                            FleetOutcome::failed(robot, "its control loop panicked".into()),
                        )],
                    }
                })
                .expect("starting a robot's thread");
            handles.push(handle);
        }
        for handle in handles {
            for (i, outcome) in handle.join().expect("a fleet worker never panics") {
                outcomes[i] = Some(outcome);
            }
        }
    });
    outcomes
        .into_iter()
        .map(|o| o.expect("every robot has an outcome"))
        .collect()
}

/// The robots of one shared worker that have something to do.
#[derive(Default)]
struct Wake {
    ready: Mutex<Vec<usize>>,
    sleeping: AtomicBool,
    changed: Condvar,
}

impl Wake {
    fn ready(&self, slot: usize) {
        self.ready
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push(slot);
        if self.sleeping.load(Ordering::Acquire) {
            self.changed.notify_one();
        }
    }
}

/// Steps `robots` as their percepts and actions arrive and their deadlines pass, until
/// `stop`; each robot's step is isolated: a panic ends that robot's loop alone.
fn step_shared(
    robots: Vec<(usize, Robot)>,
    wake: &Wake,
    stop: &AtomicBool,
) -> Vec<(usize, FleetOutcome)> {
    let mut robots: Vec<(usize, Robot, Polled)> = robots
        .into_iter()
        .map(|(i, (runtime, adapter))| {
            let polled = Polled::new(runtime.config());
            (i, (runtime, adapter), polled)
        })
        .collect();
    let now = Instant::now();
    let mut next_at: Vec<Option<Instant>> = vec![Some(now); robots.len()];
    let mut failed: Vec<(usize, FleetOutcome)> = Vec::new();
    let mut due: Vec<usize> = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        due.append(&mut wake.ready.lock().unwrap_or_else(|e| e.into_inner()));
        due.extend((0..robots.len()).filter(|&k| next_at[k].is_some_and(|t| t <= now)));
        due.sort_unstable();
        due.dedup();
        for &k in &due {
            if next_at[k].is_none() {
                continue;
            }
            let (_, (runtime, adapter), polled) = &mut robots[k];
            match catch_unwind(AssertUnwindSafe(|| runtime.poll(adapter.as_mut(), polled))) {
                Ok(at) => next_at[k] = Some(at),
                Err(_) => {
                    next_at[k] = None;
                    let _ = catch_unwind(AssertUnwindSafe(|| adapter.stop()));
                    let robot = runtime.config().robot.clone();
                    failed.push((
                        robots[k].0,
                        FleetOutcome::failed(robot, "its control loop panicked".into()),
                    ));
                }
            }
        }
        due.clear();
        // Sleep until the next deadline, an arrival, or a look at `stop`.
        let until = next_at
            .iter()
            .flatten()
            .min()
            .copied()
            .unwrap_or(now + Duration::from_millis(50))
            .min(Instant::now() + Duration::from_millis(50));
        let mut ready = wake.ready.lock().unwrap_or_else(|e| e.into_inner());
        wake.sleeping.store(true, Ordering::Release);
        while ready.is_empty() && !stop.load(Ordering::Relaxed) {
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            ready = wake
                .changed
                .wait_timeout(ready, left)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
        wake.sleeping.store(false, Ordering::Release);
    }
    let mut outcomes = failed;
    for (k, (i, (runtime, adapter), _)) in robots.iter_mut().enumerate() {
        if next_at[k].is_none() {
            continue;
        }
        let robot = runtime.config().robot.clone();
        let outcome = match catch_unwind(AssertUnwindSafe(|| runtime.shut_down(adapter.as_mut()))) {
            Ok(report) => FleetOutcome {
                robot,
                result: Ok(report),
                latencies: Some(runtime.latencies().clone()),
            },
            Err(_) => FleetOutcome::failed(robot, "its shutdown panicked".into()),
        };
        outcomes.push((*i, outcome));
    }
    outcomes
}

/// Robot ids from `--robots`: comma-separated ids, where `PREFIX<A>..<B>` stands for
/// `PREFIX<A>` to `PREFIX<B>`, both included (`robot-0..99` is 100 robots). Duplicates are
/// refused.
pub fn parse_robot_ids(spec: &str) -> Result<Vec<String>, String> {
    let mut ids = Vec::new();
    for item in spec.split(',').map(str::trim) {
        if item.is_empty() {
            return Err(format!("an empty robot id in {spec:?}"));
        }
        match item.split_once("..") {
            Some((head, last)) => {
                let digits = head.len() - head.trim_end_matches(|c: char| c.is_ascii_digit()).len();
                let (prefix, first) = head.split_at(head.len() - digits);
                let (Ok(first), Ok(last)) = (first.parse::<u64>(), last.parse::<u64>()) else {
                    return Err(format!(
                        "{item:?}: a range is PREFIX<first>..<last>, as robot-0..99"
                    ));
                };
                if first > last {
                    return Err(format!("{item:?}: the range is empty"));
                }
                ids.extend((first..=last).map(|k| format!("{prefix}{k}")));
            }
            None => ids.push(item.to_owned()),
        }
    }
    let mut sorted = ids.clone();
    sorted.sort();
    if let Some(w) = sorted.windows(2).find(|w| w[0] == w[1]) {
        return Err(format!("robot {} is named twice", w[0]));
    }
    Ok(ids)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robot_lists_and_ranges() {
        assert_eq!(parse_robot_ids("robot-0").unwrap(), ["robot-0"]);
        assert_eq!(
            parse_robot_ids("robot-0..2, scout").unwrap(),
            ["robot-0", "robot-1", "robot-2", "scout"]
        );
        assert_eq!(parse_robot_ids("r8..10").unwrap(), ["r8", "r9", "r10"]);
        assert_eq!(parse_robot_ids("robot-0..999").unwrap().len(), 1000);
        for bad in [
            "",
            "robot-0,,robot-1",
            "robot-..3",
            "robot-3..1",
            "robot-0..x",
        ] {
            assert!(parse_robot_ids(bad).is_err(), "{bad:?}");
        }
        assert!(
            parse_robot_ids("robot-0..3,robot-2")
                .unwrap_err()
                .contains("twice")
        );
    }
}
