//! What one robot knows about the world at one instant, in world coordinates.
//!
//! The simulator builds percepts from its state; on a real robot the runtime builds them
//! from motion capture and the robot's sensors. The observation encoder turns a percept
//! into the policy's egocentric input, so both paths feed the policy identically.

use crate::geometry::{Point, Pose2, PoseExt, Vec2, is_finite};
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

    /// The first part that is not a number a robot may act on (NaN or infinite in any
    /// component, a rotation off unit length), or `None` when every part is usable.
    /// A runtime refuses such a percept whole and stops: it never drives on a partly
    /// repaired one.
    pub fn invalid_part(&self) -> Option<&'static str> {
        let point = |p: &Point| is_finite(&p.coords);
        if !self.pose.is_valid() {
            return Some("own pose");
        }
        if !(self.twist.v.is_finite() && self.twist.w.is_finite() && is_finite(&self.velocity)) {
            return Some("own motion");
        }
        if !self
            .neighbours
            .iter()
            .all(|n| n.pose.is_valid() && is_finite(&n.velocity))
        {
            return Some("a neighbour");
        }
        if !point(&self.nearest_wall_point) {
            return Some("the wall point");
        }
        if self
            .prey
            .is_some_and(|p| !(point(&p.position) && is_finite(&p.velocity)))
        {
            return Some("the prey");
        }
        if self
            .target
            .is_some_and(|t| !(point(&t.centre) && t.radius.is_finite()))
        {
            return Some("the target");
        }
        if !self.obstacles.iter().all(|o| point(&o.nearest_point)) {
            return Some("an obstacle");
        }
        if self
            .ir_proximity
            .is_some_and(|ir| !ir.iter().all(|v| v.is_finite()))
        {
            return Some("the IR readings");
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Isometry2, UnitComplex, pose};

    #[test]
    fn one_bad_component_anywhere_makes_the_percept_invalid() {
        let good = Percept {
            pose: pose(0.1, 0.2, 0.3),
            neighbours: vec![NeighbourPercept {
                pose: pose(0.5, 0.2, 1.0),
                velocity: Vec2::new(0.1, 0.0),
            }],
            prey: Some(TrackPercept::default()),
            target: Some(TargetPercept {
                centre: Point::new(1.0, 1.0),
                radius: 0.2,
            }),
            obstacles: vec![ObstaclePercept::default()],
            ir_proximity: Some([0.0; 8]),
            ..Percept::default()
        };
        assert_eq!(good.invalid_part(), None);
        let stretched = Isometry2::from_parts(
            nalgebra::Translation2::new(0.1, 0.2),
            UnitComplex::new_unchecked(nalgebra::Complex::new(0.8, 0.8)),
        );
        type Corrupt = Box<dyn Fn(&mut Percept)>;
        let cases: Vec<(&str, Corrupt)> = vec![
            (
                "own pose",
                Box::new(|p| p.pose.translation.vector.y = f32::NAN),
            ),
            ("own pose", Box::new(move |p| p.pose = stretched)),
            ("own motion", Box::new(|p| p.twist.w = f32::INFINITY)),
            ("own motion", Box::new(|p| p.velocity.x = f32::NAN)),
            (
                "a neighbour",
                Box::new(move |p| p.neighbours[0].pose = stretched),
            ),
            (
                "a neighbour",
                Box::new(|p| p.neighbours[0].velocity.y = f32::NAN),
            ),
            (
                "the wall point",
                Box::new(|p| p.nearest_wall_point.x = f32::NAN),
            ),
            (
                "the prey",
                Box::new(|p| p.prey.as_mut().unwrap().velocity.x = f32::NAN),
            ),
            (
                "the target",
                Box::new(|p| p.target.as_mut().unwrap().radius = f32::NAN),
            ),
            (
                "an obstacle",
                Box::new(|p| p.obstacles[0].nearest_point.y = f32::INFINITY),
            ),
            (
                "the IR readings",
                Box::new(|p| p.ir_proximity.as_mut().unwrap()[7] = f32::NAN),
            ),
        ];
        for (part, corrupt) in cases {
            let mut bad = good.clone();
            corrupt(&mut bad);
            assert_eq!(bad.invalid_part(), Some(part));
        }
    }
}
