//! A real (or emulated) E-puck2 as the runtime's robot: wheels and IR over the Wi-Fi link,
//! its pose and its team's from motion capture, walls, obstacles and target from the task.

use super::link::{EpuckLink, LinkConfig};
use super::protocol::Command;
use crate::mocap::{BodyMap, FreshnessRules, PREY_BODY, PoseBoard, PoseCounts};
use crate::{AdapterError, BodyKind, RobotAdapter, Sensed, SensedBody};
use hcswarm_core::{Percept, TargetPercept, WheelSpeeds};
use hcswarm_task::{Scene, TaskConfig, Tracked, default_robot_ids};
use hcswarm_transport::now_ns;
use serde::{Deserialize, Serialize};
use std::collections::HashSet;
use std::time::{Duration, Instant};

/// How one E-puck2 is reached and seen.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpuckConfig {
    /// The robot's Wi-Fi address, `host:port` (the firmware listens on port 1000).
    pub address: String,
    /// Motion-capture rigid body names of the team's robots (and the prey), where they are
    /// not the robot ids.
    #[serde(default)]
    pub bodies: BodyMap,
    /// Navigation's target region, as marked in the arena.
    #[serde(default)]
    pub target: Option<TargetPercept>,
    /// A pose older than this (by this host's clock) is no fix: the robot stops, and a
    /// neighbour's track counts as lost. Default 3 control periods.
    #[serde(default)]
    pub pose_timeout: Option<Duration>,
    /// How far a pose's stamp may run ahead of its body's stream before it is refused as
    /// future-stamped. Default 20 ms.
    #[serde(default)]
    pub future_tolerance: Option<Duration>,
    /// The team's robot ids: any other tracked body but the prey is a stranger, kept clear
    /// of in full. Default `robot-0` .. `robot-{N-1}` for the task's team of N.
    #[serde(default)]
    pub team: Option<Vec<String>>,
}

impl EpuckConfig {
    pub fn new(address: &str) -> Self {
        Self {
            address: address.to_owned(),
            bodies: BodyMap::default(),
            target: None,
            pose_timeout: None,
            future_tolerance: None,
            team: None,
        }
    }
}

/// One E-puck2 driven over Wi-Fi, seen by motion capture.
pub struct EpuckAdapter {
    robot: String,
    link: EpuckLink,
    board: PoseBoard,
    scene: Scene,
    period: Duration,
    pose_timeout: Duration,
    team: HashSet<String>,
    next_tick: Instant,
    seq: u64,
    others: Vec<Tracked>,
}

impl EpuckAdapter {
    /// Starts the link to `config.address` and listens to the swarm's poses on `session`.
    pub fn new(
        session: &zenoh::Session,
        swarm: &str,
        robot: &str,
        task: &TaskConfig,
        config: &EpuckConfig,
    ) -> Result<Self, AdapterError> {
        let period = Duration::from_secs_f32(task.control_period_s);
        let mut rules = FreshnessRules::for_period(period);
        rules.pose_timeout = config.pose_timeout.unwrap_or(rules.pose_timeout);
        rules.future_tolerance = config.future_tolerance.unwrap_or(rules.future_tolerance);
        let team: HashSet<String> = match &config.team {
            Some(ids) => ids.iter().cloned().collect(),
            None => default_robot_ids(task.n_agents).into_iter().collect(),
        };
        if !team.contains(robot) {
            return Err(AdapterError::Config(format!(
                "{robot} is not in the team {team:?}"
            )));
        }
        let pose_timeout = rules.pose_timeout;
        let board = PoseBoard::new(session, swarm, config.bodies.clone(), rules)?;
        Ok(Self {
            robot: robot.to_owned(),
            link: EpuckLink::start(LinkConfig::new(&config.address)),
            board,
            scene: Scene::for_task(task, config.target),
            period,
            pose_timeout,
            team,
            next_tick: Instant::now(),
            seq: 0,
            others: Vec::new(),
        })
    }

    /// The link, for its counters.
    pub fn link(&self) -> &EpuckLink {
        &self.link
    }

    /// What became of the pose messages so far.
    pub fn pose_counts(&self) -> PoseCounts {
        self.board.counts()
    }
}

impl RobotAdapter for EpuckAdapter {
    /// Waits for the next tick of the robot's own control clock (a real robot has no
    /// simulator to pace it), then assembles the percept from the freshest poses.
    fn sense(&mut self, _timeout: Duration) -> Result<Option<Sensed>, AdapterError> {
        let now = Instant::now();
        if self.next_tick > now {
            std::thread::sleep(self.next_tick - now);
            self.next_tick += self.period;
        } else {
            // Behind by more than a tick: restart the clock rather than run ticks back to back.
            self.next_tick = now + self.period;
        }
        if let Some(reason) = self.link.down().or_else(|| self.link.too_slow()) {
            return Err(AdapterError::LinkLost(reason));
        }
        let mut tracks = self.board.tracks();
        let timeout = self.pose_timeout;
        let Some(me) = tracks.remove(&self.robot).filter(|t| t.age <= timeout) else {
            return Ok(None);
        };
        let prey = tracks
            .remove(PREY_BODY)
            .filter(|t| t.age <= timeout)
            .map(|t| t.tracked);
        // The policy sees fresh teammates, as in training; the filter sees every body.
        self.others.clear();
        let mut bodies = Vec::with_capacity(tracks.len());
        for (id, t) in &tracks {
            let kind = if t.age > timeout {
                BodyKind::Lost
            } else if self.team.contains(id) {
                self.others.push(t.tracked);
                BodyKind::Teammate
            } else {
                BodyKind::Stranger
            };
            bodies.push(SensedBody {
                pose: t.tracked.pose,
                velocity: t.tracked.motion.velocity,
                age: t.age,
                kind,
            });
        }
        let mut percept = Percept::default();
        self.scene
            .percept_into(&me.tracked, &self.others, prey.as_ref(), &mut percept);
        if let Some((sensors, _)) = self.link.sensors() {
            percept.ir_proximity = Some(sensors.proximity.map(f32::from));
        }
        self.seq += 1;
        Ok(Some(Sensed {
            percept,
            episode: 0,
            seq: self.seq,
            // When the pose was measured, on this host's clock.
            stamp_ns: now_ns().saturating_sub(me.age.as_nanos() as u64),
            pose_age: me.age,
            bodies: Some(bodies),
        }))
    }

    fn actuate(&mut self, _sensed: &Sensed, wheels: WheelSpeeds) -> Result<(), AdapterError> {
        let command = Command::drive(wheels.left.round() as i16, wheels.right.round() as i16);
        self.link.send(&command).map_err(AdapterError::LinkLost)
    }

    fn stop(&mut self) {
        let _ = self.link.send(&Command::drive(0, 0));
    }

    fn dropped(&self) -> u64 {
        self.board.dropped() + self.link.bad_bytes()
    }
}
