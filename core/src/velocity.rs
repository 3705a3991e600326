//! Velocities from pose differences, as a robot gets them from motion capture.
//!
//! Observations carry own, neighbour and prey velocities estimated from the last two poses,
//! never the commanded twist: a real robot measures poses, and a command is not what the
//! robot did (wheel slip, saturation, the safety filter). The simulator and the robot
//! runtime both call [`finite_difference`], so training and the floor see the same numbers.
//!
//! On an arc the estimate is the chord over the interval: its speed is low by a factor
//! `sin(phi / 2) / (phi / 2)` and its direction lags the current heading by `phi / 2`, with
//! `phi = w dt` the turn over the interval (at the E-puck2's top turn rate and 10 Hz,
//! `phi` is up to 0.49 rad: 1 % on speed, 14 degrees on direction).

use crate::geometry::{Pose2, PoseExt, UnitComplex, Vec2};
use crate::kinematics::Twist;
use serde::{Deserialize, Serialize};

/// A robot's motion over the last interval.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Motion {
    /// World-frame velocity of the axle centre, m/s.
    pub velocity: Vec2,
    /// Forward speed along the mean heading of the interval and turning rate.
    pub twist: Twist,
}

/// The motion between two poses `dt` seconds apart (`dt > 0`; otherwise no motion).
pub fn finite_difference(previous: &Pose2, current: &Pose2, dt: f32) -> Motion {
    if !(dt > 0.0 && dt.is_finite()) {
        return Motion::default();
    }
    let displacement = current.translation.vector - previous.translation.vector;
    let turn = (previous.rotation.inverse() * current.rotation).angle();
    let mean_heading = previous.rotation * UnitComplex::new(0.5 * turn);
    let forward = Vec2::new(mean_heading.re, mean_heading.im);
    Motion {
        velocity: displacement / dt,
        twist: Twist {
            v: displacement.dot(&forward) / dt,
            w: turn / dt,
        },
    }
}

/// Finite differences over a stream of time-stamped poses, for a runtime fed by motion
/// capture. A gap longer than `max_gap_s` (a lost track) restarts the estimate at zero.
#[derive(Clone, Debug)]
pub struct VelocityEstimator {
    last: Option<(Pose2, f64)>,
    motion: Motion,
    max_gap_s: f64,
}

impl VelocityEstimator {
    /// An estimator that trusts pose pairs at most `max_gap_s` apart.
    pub fn new(max_gap_s: f64) -> Self {
        Self {
            last: None,
            motion: Motion::default(),
            max_gap_s,
        }
    }

    /// Takes a pose measured at `time_s` and returns the motion since the previous one.
    /// Samples out of order or repeated keep the previous estimate.
    pub fn update(&mut self, pose: Pose2, time_s: f64) -> Motion {
        if !pose.is_finite() || !time_s.is_finite() {
            return self.motion;
        }
        match self.last {
            Some((_, t)) if time_s <= t => return self.motion,
            Some((previous, t)) if time_s - t <= self.max_gap_s => {
                self.motion = finite_difference(&previous, &pose, (time_s - t) as f32);
            }
            _ => self.motion = Motion::default(),
        }
        self.last = Some((pose, time_s));
        self.motion
    }

    /// The latest estimate.
    pub fn motion(&self) -> Motion {
        self.motion
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::pose;
    use crate::kinematics::Calibration;

    /// Exact pose after `t` seconds of the twist `(v, w)` from the origin, heading 0.
    fn arc(v: f32, w: f32, t: f32) -> Pose2 {
        if w.abs() < 1e-9 {
            return pose(v * t, 0.0, 0.0);
        }
        let r = v / w;
        pose(r * (w * t).sin(), r * (1.0 - (w * t).cos()), w * t)
    }

    #[test]
    fn straight_motion_is_exact() {
        let m = finite_difference(&pose(0.0, 0.0, 0.5), &pose(0.01, 0.005, 0.5), 0.1);
        assert!((m.velocity - Vec2::new(0.1, 0.05)).norm() < 1e-5);
        assert!(m.twist.w.abs() < 1e-5);
        // Forward speed is the displacement along the heading.
        let along = 0.1 * 0.5f32.cos() + 0.05 * 0.5f32.sin();
        assert!((m.twist.v - along).abs() < 1e-5);
    }

    #[test]
    fn curved_motion_within_the_stated_error() {
        let c = Calibration::E_PUCK2;
        let dt = 0.1;
        for (v, w) in [
            (0.1, 0.5),
            (0.12, 2.0),
            (0.05, -3.0),
            (0.0, c.top_turn_rate()),
        ] {
            let t0 = 1.3;
            let m = finite_difference(&arc(v, w, t0), &arc(v, w, t0 + dt), dt);
            let phi = w * dt;
            assert!(
                (m.twist.w - w).abs() < 1e-3,
                "turn rate {} vs {w}",
                m.twist.w
            );
            // Speed low by sin(phi/2)/(phi/2) at most, so within 1.1 % at these turns.
            let speed = m.velocity.norm();
            assert!(
                (speed - v).abs() <= 0.011 * v + 1e-5,
                "speed {speed} vs {v}"
            );
            assert!((m.twist.v - speed).abs() < 1e-5);
            // The direction lags the end heading by phi / 2.
            if v > 0.0 {
                let end_heading = arc(v, w, t0 + dt).heading();
                let lag = (end_heading - m.velocity.y.atan2(m.velocity.x)).abs();
                assert!(
                    (lag - 0.5 * phi.abs()).abs() < 1e-3,
                    "lag {lag} vs {}",
                    phi / 2.0
                );
            }
        }
    }

    #[test]
    fn estimator_restarts_after_gaps_and_ignores_old_samples() {
        let mut e = VelocityEstimator::new(0.5);
        assert_eq!(e.update(pose(0.0, 0.0, 0.0), 1.0), Motion::default());
        let m = e.update(pose(0.01, 0.0, 0.0), 1.1);
        assert!((m.velocity.x - 0.1).abs() < 1e-5);
        // A repeated or older stamp keeps the estimate.
        assert_eq!(e.update(pose(5.0, 5.0, 0.0), 1.1), m);
        assert_eq!(e.update(pose(5.0, 5.0, 0.0), 0.9), m);
        // A gap longer than 0.5 s: no velocity from a stale pair.
        assert_eq!(e.update(pose(0.5, 0.0, 0.0), 2.0), Motion::default());
        let m = e.update(pose(0.52, 0.0, 0.0), 2.1);
        assert!((m.velocity.x - 0.2).abs() < 1e-4);
    }
}
