//! What the safety filter reports, and how its velocity becomes wheel speeds.

use hcswarm_core::{Calibration, Pose2, Twist, Vec2, WheelSpeeds, planar_to_twist};
use serde::{Deserialize, Serialize};
use std::time::Duration;

/// One side of the arena.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Wall {
    East,
    West,
    North,
    South,
}

/// A constraint of the QP.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ConstraintId {
    /// Neighbour at this index of [`crate::SafetyInput::neighbours`]: the projected points.
    Neighbour(usize),
    /// The same neighbour's body: the axle centres, close only inside the pair distance.
    Body(usize),
    /// Obstacle at this index of [`crate::SafetyInput::obstacles`].
    Obstacle(usize),
    Wall(Wall),
    /// The speed bound.
    Speed,
}

/// Why the filter braked.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum BrakeReason {
    /// A pose, velocity or obstacle was NaN or infinite.
    InvalidInput,
    /// No separating direction exists: this robot stands exactly on a neighbour or on an
    /// obstacle's centre.
    Overlap(ConstraintId),
    /// The solver stopped without a solution (its status, as clarabel names it, or the
    /// iteration limit).
    SolverFailed(String),
    /// The solver's answer was not finite or broke a constraint.
    BadSolution,
}

/// Outcome of one filter call.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum FilterStatus {
    /// The nominal velocity satisfied every constraint; no QP was solved.
    Nominal,
    /// The QP was solved; the velocity is its optimum (possibly a sidestep, see
    /// [`SafetyOutput::sidestep`]).
    Solved,
    /// The filter commands a stop.
    Braking(BrakeReason),
    /// The robot holds still on purpose: the QP was degenerate (a crowd packed closer than
    /// the safety distance, constraints nearly parallel) and no shift of the scene by
    /// [`crate::DEGENERATE_SHIFT_M`] made it solvable. Holding never closes a gap.
    Holding,
}

/// The filter's answer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SafetyOutput {
    /// Safe world-frame velocity of the projected point, m/s.
    pub velocity: Vec2,
    /// Whether `velocity` differs from the nominal one scaled to the top speed (braking
    /// counts; scaling a too-fast nominal down does not).
    pub intervened: bool,
    pub status: FilterStatus,
    /// Constraints that hold with equality at `velocity`.
    pub active: Vec<ConstraintId>,
    /// Constraints that entered the QP.
    pub constraints: usize,
    /// Of those, barriers already violated (the robot is inside a safety distance).
    pub violated: usize,
    /// With violated barriers: the share of the demanded escape speed delivered along each,
    /// in [0, 1] (0: nothing separates them, the robot holds still or slides along). 1 otherwise.
    pub escape_level: f32,
    /// Whether the deadlock rule turned the nominal right to get the robot moving.
    pub sidestep: bool,
    /// Whether the deadlock rule gave up on this robot for now: its sidesteps made no
    /// progress, so it settles where it is blocked instead of orbiting
    /// ([`crate::SafetyConfig::sidestep_patience_ticks`]).
    pub settled: bool,
    /// Interior-point iterations (0 when no QP was solved).
    pub iterations: u32,
    /// Time spent in the filter call.
    pub solve_time: Duration,
}

impl SafetyOutput {
    /// Whether the output is a braking command.
    pub fn is_braking(&self) -> bool {
        matches!(self.status, FilterStatus::Braking(_))
    }

    /// Whether the robot is jammed: inside a safety distance with no admissible escape
    /// (it holds still or slides along; it moves once a neighbour makes room), or holding
    /// on a degenerate scene.
    pub fn is_jammed(&self) -> bool {
        self.status == FilterStatus::Holding || (self.violated > 0 && self.escape_level == 0.0)
    }

    /// Body-frame twist realising `velocity` for a robot at `pose`.
    pub fn twist(&self, pose: &Pose2, projection_distance_m: f32) -> Twist {
        planar_to_twist(
            pose.inverse_transform_vector(&self.velocity),
            projection_distance_m,
        )
    }

    /// Wheel speeds within the motor limits; saturation keeps the wheel ratio, so the
    /// direction the filter approved is kept and only the speed drops.
    pub fn wheels(
        &self,
        pose: &Pose2,
        projection_distance_m: f32,
        calibration: &Calibration,
    ) -> WheelSpeeds {
        calibration.saturate(calibration.twist_to_wheels(self.twist(pose, projection_distance_m)))
    }

    /// The velocity as a normalised policy action `[ux, uy]` in the robot's body frame.
    pub fn action(&self, pose: &Pose2, top_speed: f32) -> [f32; 2] {
        let body = pose.inverse_transform_vector(&self.velocity) / top_speed;
        [body.x.clamp(-1.0, 1.0), body.y.clamp(-1.0, 1.0)]
    }
}
