//! Wire messages: versioned structs encoded as MessagePack maps.
//!
//! Every payload is one MessagePack map with field names as keys (`rmp_serde::to_vec_named`),
//! so Python reads it with `msgpack.unpackb(payload)` and any MessagePack decoder can too.
//! Floats travel as float32, integers in their smallest MessagePack form. Each message
//! carries `wire`, the [`WIRE_VERSION`] it was written with; decoders refuse other versions
//! with [`WireError::Version`] rather than guessing.

use crate::geometry::{Obstacle, Point, Pose2};
use crate::kinematics::WheelSpeeds;
use crate::percept::{Percept, TargetPercept};
use crate::task::Task;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

/// Version of the wire messages in this module.
pub const WIRE_VERSION: u16 = 2;

/// Why a payload could not be decoded.
#[derive(Debug, thiserror::Error)]
pub enum WireError {
    /// The payload is not a MessagePack map of the expected shape.
    #[error("malformed {kind} payload: {source}")]
    Malformed {
        kind: &'static str,
        #[source]
        source: rmp_serde::decode::Error,
    },
    /// The payload was written with another wire version.
    #[error("{kind} payload has wire version {got}, this build speaks {WIRE_VERSION}")]
    Version { kind: &'static str, got: u16 },
}

/// A message type that travels over Zenoh.
pub trait WireMessage: Serialize + DeserializeOwned {
    /// Short name used in errors and metrics.
    const KIND: &'static str;

    /// The wire version the message carries.
    fn wire_version(&self) -> u16;

    /// Encodes the message as a MessagePack map.
    fn to_bytes(&self) -> Vec<u8> {
        rmp_serde::to_vec_named(self).expect("wire messages always serialise")
    }

    /// Decodes and checks the wire version.
    fn from_bytes(bytes: &[u8]) -> Result<Self, WireError> {
        match rmp_serde::from_slice::<Self>(bytes) {
            Ok(msg) if msg.wire_version() == WIRE_VERSION => Ok(msg),
            Ok(msg) => Err(WireError::Version {
                kind: Self::KIND,
                got: msg.wire_version(),
            }),
            Err(source) => {
                // A payload of another version may fail to parse; name the version if it has one.
                #[derive(Deserialize)]
                struct Probe {
                    wire: u16,
                }
                match rmp_serde::from_slice::<Probe>(bytes) {
                    Ok(p) if p.wire != WIRE_VERSION => Err(WireError::Version {
                        kind: Self::KIND,
                        got: p.wire,
                    }),
                    _ => Err(WireError::Malformed {
                        kind: Self::KIND,
                        source,
                    }),
                }
            }
        }
    }
}

macro_rules! wire_message {
    ($ty:ty, $kind:literal) => {
        impl WireMessage for $ty {
            const KIND: &'static str = $kind;
            fn wire_version(&self) -> u16 {
                self.wire
            }
        }
    };
}

/// A robot's encoded observation for one control tick (`hcswarm/<swarm>/robot/<id>/obs`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObservationMsg {
    pub wire: u16,
    pub robot: String,
    /// Increments when the robot starts a new episode; the policy server resets its history.
    pub episode: u64,
    /// Control tick within the episode; the action answering it carries the same number.
    pub seq: u64,
    /// Sender's clock, nanoseconds since the Unix epoch.
    pub stamp_ns: u64,
    pub task: Task,
    /// Observation layout version ([`crate::OBSERVATION_LAYOUT_VERSION`]).
    pub layout: u32,
    pub obs: Vec<f32>,
}
wire_message!(ObservationMsg, "observation");

/// The policy's answer to one observation (`hcswarm/<swarm>/robot/<id>/action`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActionMsg {
    pub wire: u16,
    pub robot: String,
    pub episode: u64,
    /// Sequence number of the observation this answers.
    pub seq: u64,
    pub stamp_ns: u64,
    /// Name and version of the bundle that produced the action.
    pub bundle: String,
    pub bundle_version: String,
    /// Desired body-frame planar velocity, each component in [-1, 1] of the top speed.
    pub action: [f32; 2],
    /// Consensus class of each layer (empty for bundles without consensus).
    pub classes: Vec<u32>,
}
wire_message!(ActionMsg, "action");

/// Wheel speeds for one robot (`hcswarm/<swarm>/robot/<id>/wheels`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WheelCommandMsg {
    pub wire: u16,
    pub robot: String,
    /// Episode and tick of the percept this command answers.
    pub episode: u64,
    pub seq: u64,
    pub stamp_ns: u64,
    /// Motor steps per second, already saturated to the robot's limit.
    pub wheels: WheelSpeeds,
}
wire_message!(WheelCommandMsg, "wheels");

/// A robot's percept (`hcswarm/<swarm>/robot/<id>/percept`), from the simulator or sensors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PerceptMsg {
    pub wire: u16,
    pub robot: String,
    /// Episode of the simulator node (0 for a real robot).
    pub episode: u64,
    /// Control tick within the episode; the robot's wheel command for it carries the same number.
    pub seq: u64,
    pub stamp_ns: u64,
    pub percept: Percept,
}
wire_message!(PerceptMsg, "percept");

/// One measured pose of a tracked body (`hcswarm/<swarm>/mocap/<id>/pose`), as a motion
/// capture bridge publishes it: the body's axle centre and heading in the arena frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseMsg {
    pub wire: u16,
    /// The tracked body: a robot id, or `prey` for Predator-Prey's prey.
    pub body: String,
    /// When the pose was measured, nanoseconds since the Unix epoch.
    pub stamp_ns: u64,
    pub pose: Pose2,
}
wire_message!(PoseMsg, "pose");

/// The simulator's ground truth after each tick (`hcswarm/<swarm>/sim/state`), for viewers
/// and tests.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SimStateMsg {
    pub wire: u16,
    pub episode: u64,
    /// Ticks taken in the episode.
    pub step: u32,
    pub stamp_ns: u64,
    /// Robot ids, in the order of `poses`.
    pub robots: Vec<String>,
    pub poses: Vec<Pose2>,
    pub prey: Option<Point>,
    pub target: Option<TargetPercept>,
    /// Robot-robot contacts and robot-obstacle contacts during the tick.
    pub robot_contacts: u32,
    pub obstacle_contacts: u32,
    /// Robots whose wheel command for this tick did not arrive in time (they held still).
    pub late_robots: Vec<String>,
}
wire_message!(SimStateMsg, "sim-state");

/// The static part of a simulated world (`hcswarm/<swarm>/sim/scene`): sent on each
/// episode's first tick and every [`SCENE_PERIOD_TICKS`] ticks after, so a viewer or a
/// recorder that joins late draws the arena, and a recording can be re-run
/// (`hcswarm replay --verify`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneMsg {
    pub wire: u16,
    pub episode: u64,
    pub stamp_ns: u64,
    pub task: Task,
    /// Half the side of the square arena centred on the origin, metres.
    pub half_extent: f32,
    pub obstacles: Vec<Obstacle>,
    /// Navigation's target region of this episode.
    pub target: Option<TargetPercept>,
    pub sensing_radius: f32,
    /// A robot body's radius, metres.
    pub robot_radius: f32,
    /// Robot ids, in the order of [`SimStateMsg::poses`].
    pub robots: Vec<String>,
    /// The simulator's seed: episode k of a seed starts the same whatever the policy does.
    pub seed: u64,
    /// The task's whole configuration as JSON (`hcswarm_sim::TaskConfig`), to re-run it.
    pub config_json: String,
}
wire_message!(SceneMsg, "scene");

/// Ticks between two [`SceneMsg`]s of one episode.
pub const SCENE_PERIOD_TICKS: u32 = 10;

/// The end of a simulator episode (`hcswarm/<swarm>/sim/episode`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMsg {
    pub wire: u16,
    pub episode: u64,
    /// Ticks until completion, or the limit.
    pub steps: u32,
    /// Whether the task was completed.
    pub success: bool,
    /// Robot-robot and robot-obstacle contacts over the episode.
    pub collisions: u32,
    /// Ticks on which some robot's command was late.
    pub late_ticks: u32,
}
wire_message!(EpisodeMsg, "episode");

/// What a robot's runtime is doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RobotMode {
    /// Driving under the policy and the safety filter.
    Running,
    /// Stopped for the reason given beside it; resumes when the cause is gone.
    Stopped,
}

/// Periodic health report of one runtime (`hcswarm/<swarm>/robot/<id>/status`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StatusMsg {
    pub wire: u16,
    pub robot: String,
    pub stamp_ns: u64,
    pub mode: RobotMode,
    /// Why the robot is stopped, when it is.
    pub reason: Option<String>,
    /// Control ticks run so far.
    pub ticks: u64,
    /// Ticks on which the safety filter changed the policy's command.
    pub interventions: u64,
    /// Malformed or wrong-version messages dropped so far.
    pub dropped: u64,
    /// Ticks on which the robot stopped (no fresh action, no fresh sensing, a lost link).
    pub stopped_ticks: u64,
    /// Latency of each stage of the control loop since the runtime started.
    pub latency: Vec<StageLatency>,
}
wire_message!(StatusMsg, "status");

/// Latency figures of one stage of a runtime's control loop.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StageLatency {
    /// `sense`, `policy` (observation out to action in), `filter`, `actuate`, or `total`
    /// (sensing to wheels).
    pub stage: String,
    pub count: u64,
    pub p50_us: f32,
    pub p99_us: f32,
    pub max_us: f32,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn observation() -> ObservationMsg {
        ObservationMsg {
            wire: WIRE_VERSION,
            robot: "epuck-3".into(),
            episode: 2,
            seq: 41,
            stamp_ns: 1_700_000_000_000_000_000,
            task: Task::Navigation,
            layout: crate::OBSERVATION_LAYOUT_VERSION,
            obs: vec![0.5, -0.25, 1.0],
        }
    }

    #[test]
    fn round_trip() {
        let msg = observation();
        let bytes = msg.to_bytes();
        assert_eq!(ObservationMsg::from_bytes(&bytes).unwrap(), msg);
        let action = ActionMsg {
            wire: WIRE_VERSION,
            robot: "a".into(),
            episode: 0,
            seq: 7,
            stamp_ns: 1,
            bundle: "rendezvous-mappo".into(),
            bundle_version: "3".into(),
            action: [0.1, -1.0],
            classes: vec![2, 0, 3],
        };
        assert_eq!(ActionMsg::from_bytes(&action.to_bytes()).unwrap(), action);
    }

    #[test]
    fn payload_is_a_named_msgpack_map_with_float32() {
        let bytes = observation().to_bytes();
        // 0x88: a fixmap of 8 entries; the first key is the fixstr "wire".
        assert_eq!(bytes[0], 0x88);
        assert_eq!(&bytes[1..6], b"\xa4wire");
        // 0.5 as MessagePack float32: 0xca 3f 00 00 00.
        assert!(
            bytes
                .windows(5)
                .any(|w| w == [0xca, 0x3f, 0x00, 0x00, 0x00])
        );
        // The task travels as its kebab-case name.
        assert!(bytes.windows(10).any(|w| w == b"navigation"));
    }

    #[test]
    fn poses_travel_as_nalgebra_writes_them() {
        let msg = PoseMsg {
            wire: WIRE_VERSION,
            body: "epuck-1".into(),
            stamp_ns: 5,
            pose: crate::geometry::pose(0.5, -0.25, 0.0),
        };
        let bytes = msg.to_bytes();
        assert_eq!(PoseMsg::from_bytes(&bytes).unwrap(), msg);
        // {"rotation": [cos, sin], "translation": [x, y]}, readable by any MessagePack decoder.
        #[derive(Deserialize)]
        struct Plain {
            pose: PlainPose,
        }
        #[derive(Deserialize)]
        struct PlainPose {
            rotation: [f32; 2],
            translation: [f32; 2],
        }
        let plain: Plain = rmp_serde::from_slice(&bytes).unwrap();
        assert_eq!(plain.pose.rotation, [1.0, 0.0]);
        assert_eq!(plain.pose.translation, [0.5, -0.25]);
    }

    #[test]
    fn malformed_and_wrong_version_are_refused() {
        assert!(matches!(
            ObservationMsg::from_bytes(b"\x01\x02garbage"),
            Err(WireError::Malformed { .. })
        ));
        let mut msg = observation();
        msg.wire = 9;
        let err = ObservationMsg::from_bytes(&msg.to_bytes()).unwrap_err();
        assert!(matches!(err, WireError::Version { got: 9, .. }), "{err}");
        // A different message's payload does not parse as an observation.
        let status = StatusMsg {
            wire: WIRE_VERSION,
            robot: "a".into(),
            stamp_ns: 0,
            mode: RobotMode::Stopped,
            reason: Some("no action".into()),
            ticks: 3,
            interventions: 0,
            dropped: 1,
            stopped_ticks: 2,
            latency: vec![StageLatency {
                stage: "policy".into(),
                count: 3,
                p50_us: 900.0,
                p99_us: 2100.0,
                max_us: 2500.0,
            }],
        };
        assert!(ObservationMsg::from_bytes(&status.to_bytes()).is_err());
        assert_eq!(StatusMsg::from_bytes(&status.to_bytes()).unwrap(), status);
    }
}
