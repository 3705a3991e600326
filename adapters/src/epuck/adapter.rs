//! A real (or emulated) E-puck2 as the runtime's robot: wheels and IR over the Wi-Fi link,
//! its pose and its team's from motion capture, walls, obstacles and target from the task.

use super::link::{EpuckLink, LinkConfig};
use super::protocol::Command;
use crate::mocap::{BodyMap, PREY_BODY, PoseBoard};
use crate::{AdapterError, RobotAdapter, Sensed};
use hcswarm_core::{Percept, TargetPercept, WheelSpeeds};
use hcswarm_sim::{Scene, TaskConfig, Tracked};
use hcswarm_transport::now_ns;
use serde::{Deserialize, Serialize};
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
    /// A pose older than this is no fix: the robot stops. Default 3 control periods.
    #[serde(default)]
    pub pose_timeout: Option<Duration>,
}

impl EpuckConfig {
    pub fn new(address: &str) -> Self {
        Self {
            address: address.to_owned(),
            bodies: BodyMap::default(),
            target: None,
            pose_timeout: None,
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
        let pose_timeout = config.pose_timeout.unwrap_or(period * 3);
        let board = PoseBoard::new(
            session,
            swarm,
            config.bodies.clone(),
            pose_timeout.as_secs_f64(),
        )?;
        Ok(Self {
            robot: robot.to_owned(),
            link: EpuckLink::start(LinkConfig::new(&config.address)),
            board,
            scene: Scene::for_task(task, config.target),
            period,
            pose_timeout,
            next_tick: Instant::now(),
            seq: 0,
            others: Vec::new(),
        })
    }

    /// The link, for its counters.
    pub fn link(&self) -> &EpuckLink {
        &self.link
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
        if let Some(reason) = self.link.down() {
            return Err(AdapterError::LinkLost(reason));
        }
        let stamp_ns = now_ns();
        let since = stamp_ns.saturating_sub(self.pose_timeout.as_nanos() as u64);
        let mut tracks = self.board.fresh(since);
        let Some(me) = tracks.remove(&self.robot) else {
            return Ok(None);
        };
        let prey = tracks.remove(PREY_BODY).map(|t| t.tracked);
        self.others.clear();
        self.others.extend(tracks.values().map(|t| t.tracked));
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
            stamp_ns: me.stamp_ns,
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
