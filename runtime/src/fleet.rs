//! Many robots' control loops in one process, over one Zenoh session.
//!
//! Each robot keeps everything a runtime of its own has (its filter, deadlines, fail-safe,
//! status and report) and runs on a thread of its own: its loop blocks on its robot's
//! sensing and on its action deadline, and one robot's fault (an adapter that cannot
//! start, a lost link, a panic) stops that robot alone.

use crate::{Latencies, Runtime, RuntimeConfig, RuntimeReport};
use hcswarm_adapters::RobotAdapter;
use std::sync::atomic::AtomicBool;

/// How one robot's loop ended.
#[derive(Debug)]
pub struct FleetOutcome {
    pub robot: String,
    /// Its report, or why it could not run.
    pub result: Result<RuntimeReport, String>,
    /// Its stages' latency histograms, when it ran to the end.
    pub latencies: Option<Latencies>,
}

/// Runs one runtime per config on `session` until `stop` is set, each robot's adapter made
/// by `adapter` (for example a `SimAdapter` on the same session); returns every robot's
/// outcome in the configs' order.
pub fn run_fleet<F>(
    session: &zenoh::Session,
    configs: Vec<RuntimeConfig>,
    adapter: F,
    stop: &AtomicBool,
) -> Vec<FleetOutcome>
where
    F: Fn(&zenoh::Session, &RuntimeConfig) -> Result<Box<dyn RobotAdapter>, String> + Sync,
{
    let adapter = &adapter;
    std::thread::scope(|scope| {
        let handles: Vec<_> = configs
            .into_iter()
            .map(|config| {
                let robot = config.robot.clone();
                let session = session.clone();
                let handle = std::thread::Builder::new()
                    .name(format!("runtime {robot}"))
                    // The loop's frames are small; 1000 robots should not reserve 2 GiB.
                    .stack_size(256 * 1024)
                    .spawn_scoped(
                        scope,
                        move || -> Result<(RuntimeReport, Latencies), String> {
                            let mut runtime = Runtime::on_session(session.clone(), config)
                                .map_err(|e| e.to_string())?;
                            let mut robot = adapter(&session, runtime.config())?;
                            let report = runtime
                                .run(robot.as_mut(), stop)
                                .map_err(|e| e.to_string())?;
                            Ok((report, runtime.latencies().clone()))
                        },
                    )
                    .map_err(|e| format!("cannot start its thread: {e}"));
                (robot, handle)
            })
            .collect();
        handles
            .into_iter()
            .map(|(robot, handle)| {
                let result = handle.and_then(|h| {
                    h.join()
                        .unwrap_or_else(|_| Err("its control loop panicked".to_owned()))
                });
                if let Err(e) = &result {
                    tracing::error!(robot = %robot, "stopped: {e}");
                }
                match result {
                    Ok((report, latencies)) => FleetOutcome {
                        robot,
                        result: Ok(report),
                        latencies: Some(latencies),
                    },
                    Err(e) => FleetOutcome {
                        robot,
                        result: Err(e),
                        latencies: None,
                    },
                }
            })
            .collect()
    })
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
