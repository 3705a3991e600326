//! Poses from a motion-capture system, as its bridge publishes them on
//! `hcswarm/<swarm>/mocap/<body>/pose` ([`PoseMsg`]): any capture system works whose bridge
//! publishes that (OptiTrack through NatNet or its Zenoh bridge, Vicon and NOKOV through
//! VRPN), one message per rigid body and frame, in the arena frame (origin at the arena
//! centre, x east, heading counter-clockwise from x, metres and radians).
//!
//! [`PoseBoard`] keeps, per robot, the newest pose and the motion estimated from pose
//! differences ([`VelocityEstimator`], the rule tasks v2 trains with). Rigid bodies map to
//! robot ids by configuration ([`BodyMap`]); a body mapped to nothing is ignored, a
//! malformed message is dropped and counted.

use crate::AdapterError;
use hcswarm_core::{PoseExt, PoseMsg, SwarmKeys, VelocityEstimator, WIRE_VERSION, WireMessage};
use hcswarm_sim::Tracked;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use zenoh::Wait;
use zenoh::pubsub::Subscriber;

/// The body id of Predator-Prey's prey.
pub const PREY_BODY: &str = "prey";

/// Which tracked rigid body is which robot. A body not named is its own robot id.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct BodyMap(pub BTreeMap<String, String>);

impl BodyMap {
    /// The robot (or `prey`) tracked as `body`.
    pub fn robot_of<'a>(&'a self, body: &'a str) -> &'a str {
        self.0.get(body).map_or(body, String::as_str)
    }
}

/// One tracked body.
#[derive(Clone, Copy, Debug)]
pub struct Track {
    pub tracked: Tracked,
    /// When its newest pose was measured, nanoseconds since the Unix epoch.
    pub stamp_ns: u64,
}

#[derive(Default)]
struct Tracks {
    estimators: HashMap<String, VelocityEstimator>,
    latest: HashMap<String, Track>,
}

/// The newest pose and motion of every tracked body of a swarm.
pub struct PoseBoard {
    tracks: Arc<Mutex<Tracks>>,
    dropped: Arc<AtomicU64>,
    _subscriber: Subscriber<()>,
}

impl PoseBoard {
    /// Subscribes to every pose of `swarm`. Velocities restart at zero after a gap of more
    /// than `max_gap_s` between two poses of a body (a lost track).
    pub fn new(
        session: &zenoh::Session,
        swarm: &str,
        bodies: BodyMap,
        max_gap_s: f64,
    ) -> Result<Self, AdapterError> {
        let keys = SwarmKeys::new(swarm).map_err(|e| AdapterError::Config(e.to_string()))?;
        let tracks = Arc::new(Mutex::new(Tracks::default()));
        let dropped = Arc::new(AtomicU64::new(0));
        let (t, d) = (tracks.clone(), dropped.clone());
        let subscriber = session
            .declare_subscriber(keys.all_mocap_poses())
            .callback(move |sample| {
                let msg = match PoseMsg::from_bytes(&sample.payload().to_bytes()) {
                    Ok(m) if m.wire == WIRE_VERSION && m.pose.is_finite() => m,
                    _ => {
                        d.fetch_add(1, Ordering::Relaxed);
                        return;
                    }
                };
                let id = bodies.robot_of(&msg.body).to_owned();
                let mut tracks = t.lock().expect("pose board lock");
                let motion = tracks
                    .estimators
                    .entry(id.clone())
                    .or_insert_with(|| VelocityEstimator::new(max_gap_s))
                    .update(msg.pose, msg.stamp_ns as f64 * 1e-9);
                let newer = tracks
                    .latest
                    .get(&id)
                    .is_none_or(|old| old.stamp_ns < msg.stamp_ns);
                if newer {
                    let track = Track {
                        tracked: Tracked {
                            pose: msg.pose,
                            motion,
                        },
                        stamp_ns: msg.stamp_ns,
                    };
                    tracks.latest.insert(id, track);
                }
            })
            .wait()
            .map_err(|e| AdapterError::Zenoh(e.to_string()))?;
        Ok(Self {
            tracks,
            dropped,
            _subscriber: subscriber,
        })
    }

    /// The newest track of every body measured at or after `since_ns`.
    pub fn fresh(&self, since_ns: u64) -> HashMap<String, Track> {
        let tracks = self.tracks.lock().expect("pose board lock");
        tracks
            .latest
            .iter()
            .filter(|(_, t)| t.stamp_ns >= since_ns)
            .map(|(id, t)| (id.clone(), *t))
            .collect()
    }

    /// Pose messages dropped as malformed, of another wire version or not finite.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}
