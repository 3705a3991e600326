//! Re-running a recorded simulator run: the simulator is deterministic for a seed, so the
//! recorded wheel commands, applied tick by tick to a fresh simulator built from the
//! recorded scene (task configuration and seed), must give the recorded poses bit for bit.

use crate::{MESSAGE_ENCODING, RecordError, messages, read};
use hcswarm_core::{SceneMsg, SimStateMsg, WheelCommandMsg, WheelSpeeds, WireMessage};
use hcswarm_sim::{Env, TaskConfig};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// What [`verify`] found.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct VerifyReport {
    /// Episodes re-run from their first tick.
    pub episodes: u64,
    /// Ticks whose poses were compared.
    pub ticks: u64,
    /// Episodes the recording joined after their first tick (not re-run).
    pub skipped_episodes: u64,
    /// The first tick where the re-run left the recording, if any.
    pub divergence: Option<String>,
}

impl VerifyReport {
    /// Whether something was re-run and nothing diverged.
    pub fn reproduced(&self) -> bool {
        self.ticks > 0 && self.divergence.is_none()
    }
}

/// Re-runs the simulator episodes recorded in `path` from their recorded wheel commands and
/// compares every recorded state's poses and contacts with the re-run's.
pub fn verify(path: &Path) -> Result<VerifyReport, RecordError> {
    let bytes = read(path)?;
    let mut scene: Option<SceneMsg> = None;
    let mut states: BTreeMap<u64, Vec<SimStateMsg>> = BTreeMap::new();
    let mut wheels: HashMap<(u64, u64, String), WheelSpeeds> = HashMap::new();
    for message in messages(path, &bytes)? {
        if message.channel.message_encoding != MESSAGE_ENCODING {
            continue;
        }
        let topic = message.channel.topic.as_str();
        if topic.ends_with("/sim/scene") {
            if scene.is_none() {
                scene = SceneMsg::from_bytes(&message.data).ok();
            }
        } else if topic.ends_with("/sim/state") {
            if let Ok(s) = SimStateMsg::from_bytes(&message.data) {
                states.entry(s.episode).or_default().push(s);
            }
        } else if topic.ends_with("/wheels")
            && let Ok(w) = WheelCommandMsg::from_bytes(&message.data)
        {
            // The node steps with the first command answering a tick.
            wheels
                .entry((w.episode, w.seq, w.robot))
                .or_insert(w.wheels);
        }
    }
    let config_error = |what: String| RecordError::Config(format!("{}: {what}", path.display()));
    let scene = scene.ok_or_else(|| {
        config_error(
            "no simulator scene (sim/scene) in the recording: it is not of a simulator run, or was made by an older build".into(),
        )
    })?;
    let config: TaskConfig = serde_json::from_str(&scene.config_json)
        .map_err(|e| config_error(format!("the recorded task configuration: {e}")))?;
    let mut env = Env::new(config, scene.seed)
        .map_err(|e| config_error(format!("the recorded task configuration: {e}")))?;
    let robots = scene.robots.clone();
    let mut report = VerifyReport::default();
    let mut env_episode = 0u64;
    let mut commands = vec![WheelSpeeds::STOP; robots.len()];
    for (episode, mut recorded) in states {
        recorded.sort_by_key(|s| s.step);
        if recorded.first().is_none_or(|s| s.step != 1) {
            report.skipped_episodes += 1;
            continue;
        }
        while env_episode < episode {
            env.reset();
            env_episode += 1;
        }
        for state in &recorded {
            let tick = u64::from(state.step) - 1;
            if u64::from(env.episode_step()) != tick {
                report.divergence = Some(format!(
                    "episode {episode}: the state of tick {} is missing from the recording",
                    env.episode_step() + 1
                ));
                return Ok(report);
            }
            for (i, robot) in robots.iter().enumerate() {
                commands[i] = if state.late_robots.contains(robot) {
                    WheelSpeeds::STOP
                } else {
                    match wheels.get(&(episode, tick, robot.clone())) {
                        Some(&w) => w,
                        None => {
                            report.divergence = Some(format!(
                                "episode {episode} tick {tick}: {robot}'s wheel command is not in the recording"
                            ));
                            return Ok(report);
                        }
                    }
                };
            }
            let outcome = env.step_wheels(&commands);
            let contacts = (
                outcome.contacts.robot_robot,
                outcome.contacts.robot_obstacle,
            );
            let poses: Vec<_> = env.world().robots.iter().map(|r| r.pose).collect();
            if poses != state.poses || contacts != (state.robot_contacts, state.obstacle_contacts) {
                let worst = poses
                    .iter()
                    .zip(&state.poses)
                    .map(|(a, b)| (a.translation.vector - b.translation.vector).norm())
                    .fold(0.0f32, f32::max);
                report.divergence = Some(format!(
                    "episode {episode} step {}: the re-run is {:.3} mm from the recorded poses (contacts {contacts:?} against {:?})",
                    state.step,
                    worst * 1000.0,
                    (state.robot_contacts, state.obstacle_contacts)
                ));
                return Ok(report);
            }
            report.ticks += 1;
            if outcome.terminated || outcome.truncated {
                break;
            }
        }
        report.episodes += 1;
        env.reset();
        env_episode += 1;
    }
    Ok(report)
}
