//! How hcswarm's runtime reaches a robot.
//!
//! - [`RobotAdapter`]: the one trait the runtime drives a robot through: sense, actuate, stop.
//! - [`SimAdapter`]: a robot of the simulator node (`hcswarm_sim_node`), over Zenoh.
//! - [`epuck`]: the E-puck2 Wi-Fi protocol and the hardware adapter over TCP, with poses
//!   from a motion-capture topic ([`mocap`]).
//!
//! Architecture invariant: adapters build no simulator: what they need of a task is
//! `hcswarm_task`'s, so a robot's runtime links no simulator, renderer or thread pool.
//!
//! Architecture invariant: adapters never filter or decide; they move percepts in and wheel
//! speeds out, and report a lost link as an error so the runtime stops the robot.

pub mod epuck;
pub mod mocap;
pub mod sim_adapter;

pub use mocap::{FreshnessRules, PoseCounts};
pub use sim_adapter::SimAdapter;

use hcswarm_core::{Percept, Pose2, Vec2, WheelSpeeds};
use std::time::Duration;

/// What a robot sensed for one control tick.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Sensed {
    /// What the robot knows in world coordinates (measured poses, neighbours, landmarks).
    pub percept: Percept,
    /// Episode of the simulator node (0 on a real robot).
    pub episode: u64,
    /// Tick the percept belongs to; the wheel command for it carries the same number.
    pub seq: u64,
    /// When it was sensed, nanoseconds since the Unix epoch.
    pub stamp_ns: u64,
    /// How old the percept's own pose is by this host's clock (zero where the world waits
    /// for the robot, as the lock-step simulator does).
    pub pose_age: Duration,
    /// Every body the safety filter must keep clear of, when the adapter tracks more than
    /// the percept's neighbours (motion capture: lost tracks and bodies that are no
    /// teammate). `None`: the percept's neighbours, as fresh teammates.
    pub bodies: Option<Vec<SensedBody>>,
}

/// A body near the robot, as its adapter tracks it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensedBody {
    pub pose: Pose2,
    /// Its centre's world velocity, from pose differences.
    pub velocity: Vec2,
    /// How old its pose is by this host's clock.
    pub age: Duration,
    pub kind: BodyKind,
}

/// What a tracked body is to the robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BodyKind {
    /// A teammate tracked within the pose timeout: it runs the same filter.
    Teammate,
    /// A body whose pose is older than the pose timeout: it may be anywhere its top speed
    /// took it, and may not be filtering.
    Lost,
    /// A body tracked within the pose timeout that maps to no robot of the team (a person,
    /// another team's robot, a cart).
    Stranger,
}

/// Why an adapter could not sense or actuate.
#[derive(Debug, thiserror::Error)]
pub enum AdapterError {
    /// The link to the robot or the simulator is down (the adapter keeps reconnecting).
    #[error("link lost: {0}")]
    LinkLost(String),
    /// Zenoh refused a publisher or a subscriber.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// The swarm name or a robot id is no key chunk.
    #[error(transparent)]
    Name(#[from] hcswarm_core::InvalidChunk),
    /// The adapter's configuration cannot work.
    #[error("invalid adapter configuration: {0}")]
    Config(String),
}

/// A robot, as the runtime sees it.
pub trait RobotAdapter: Send {
    /// The next percept, waiting at most `timeout`; `Ok(None)` when none came (stale sensing).
    fn sense(&mut self, timeout: Duration) -> Result<Option<Sensed>, AdapterError>;

    /// Sends wheel speeds (steps/s, already saturated) as the answer to `sensed`.
    fn actuate(&mut self, sensed: &Sensed, wheels: WheelSpeeds) -> Result<(), AdapterError>;

    /// Stops the wheels now, best effort (the runtime calls it on every failure).
    fn stop(&mut self);

    /// Messages dropped as malformed or of another wire version so far.
    fn dropped(&self) -> u64 {
        0
    }

    /// Has `waker` called whenever a percept arrives, so one worker can step many robots
    /// without polling them; `false` when the adapter cannot (its robot then gets a thread
    /// of its own, blocking in [`RobotAdapter::sense`]).
    fn set_waker(&mut self, waker: Waker) -> bool {
        let _ = waker;
        false
    }
}

/// Called when something a control loop waits for has arrived.
pub type Waker = std::sync::Arc<dyn Fn() + Send + Sync>;
