//! What one robot knows about the world at one instant, in world coordinates.
//!
//! The simulator builds percepts from its state; on a real robot the runtime builds them
//! from motion capture and the robot's sensors. The observation encoder turns a percept
//! into the policy's egocentric input, so both paths feed the policy identically.

use crate::geometry::{Point, Pose2, Vec2};
use crate::kinematics::Twist;
use serde::{Deserialize, Serialize};

/// One robot's view of the world. All positions and velocities are in the world frame.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Percept {
    /// Own pose (centre of the wheel axle), as measured.
    pub pose: Pose2,
    /// Own forward speed and turning rate, from pose differences ([`crate::velocity`]).
    pub twist: Twist,
    /// Own world-frame velocity of the axle centre, from pose differences.
    pub velocity: Vec2,
    /// Other robots of the team; the encoder keeps the nearest ones within sensing range.
    pub neighbours: Vec<NeighbourPercept>,
    /// Closest point of the arena boundary.
    pub nearest_wall_point: Point,
    /// The prey (Predator-Prey only), when the robot has a fix on it.
    pub prey: Option<TrackPercept>,
    /// The target region (Navigation only).
    pub target: Option<TargetPercept>,
    /// Closest surface point of each static obstacle.
    pub obstacles: Vec<ObstaclePercept>,
    /// The eight IR proximity readings of a real E-puck2, when available.
    ///
    /// Observation layout 2 does not read them; they travel for logging and later layouts.
    pub ir_proximity: Option<[f32; 8]>,
}

/// Another robot as seen by this one.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct NeighbourPercept {
    /// Its pose.
    pub pose: Pose2,
    /// Its world-frame velocity (of the axle centre), from pose differences.
    pub velocity: Vec2,
}

/// A moving point of interest.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TrackPercept {
    pub position: Point,
    pub velocity: Vec2,
}

/// A circular target region.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TargetPercept {
    pub centre: Point,
    pub radius: f32,
}

/// A static obstacle, reduced to its surface point closest to the robot.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ObstaclePercept {
    pub nearest_point: Point,
}

impl Percept {
    /// Clears every list and option, keeping allocations for reuse.
    pub fn clear(&mut self) {
        self.neighbours.clear();
        self.obstacles.clear();
        self.prey = None;
        self.target = None;
        self.ir_proximity = None;
    }
}
