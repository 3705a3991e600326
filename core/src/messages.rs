//! Wire messages: versioned structs encoded as MessagePack maps.
//!
//! Every payload is one MessagePack map with field names as keys (`rmp_serde::to_vec_named`),
//! so Python reads it with `msgpack.unpackb(payload)` and any MessagePack decoder can too.
//! Floats travel as float32, integers in their smallest MessagePack form. Each message
//! carries `wire`, the [`WIRE_VERSION`] it was written with; decoders refuse other versions
//! with [`WireError::Version`] rather than guessing.

use crate::kinematics::WheelSpeeds;
use crate::percept::Percept;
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
    pub seq: u64,
    pub stamp_ns: u64,
    pub percept: Percept,
}
wire_message!(PerceptMsg, "percept");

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
}
wire_message!(StatusMsg, "status");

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
        };
        assert!(ObservationMsg::from_bytes(&status.to_bytes()).is_err());
    }
}
