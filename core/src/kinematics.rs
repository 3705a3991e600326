//! E-puck2 differential-drive kinematics: wheel speeds, body twists and the planar action.
//!
//! Wheel speeds are in motor steps per second, the unit of the E-puck2 firmware.
//! A positive twist `v` drives forward, a positive `w` turns counter-clockwise.

use crate::geometry::Vec2;
use serde::{Deserialize, Serialize};
use std::f32::consts::TAU;

/// Default distance (metres) of the controlled point ahead of the wheel axle.
///
/// The policy's action and the safety filter both act on the velocity of this point,
/// which turns the non-holonomic robot into a single integrator (Robotarium style).
pub const DEFAULT_PROJECTION_DISTANCE_M: f32 = 0.03;

/// Physical parameters of one robot; calibrate per robot where the defaults are off.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    /// Wheel radius in metres. By default 0.0205 m.
    pub wheel_radius_m: f32,
    /// Distance between the wheel contact points in metres. By default 0.053 m.
    pub axle_length_m: f32,
    /// Motor steps per wheel revolution. By default 1000.
    pub steps_per_revolution: f32,
    /// Largest wheel speed commanded, in steps/s. By default 1000 (the firmware clamps at 1100).
    pub max_wheel_speed_steps: f32,
    /// Radius of the robot's body in metres. By default 0.037 m.
    pub body_radius_m: f32,
}

impl Calibration {
    /// The E-puck2 as specified by GCtronic.
    pub const E_PUCK2: Calibration = Calibration {
        wheel_radius_m: 0.0205,
        axle_length_m: 0.053,
        steps_per_revolution: 1000.0,
        max_wheel_speed_steps: 1000.0,
        body_radius_m: 0.037,
    };

    /// Linear speed of a wheel surface (m/s) for a wheel speed in steps/s.
    pub fn steps_to_linear(&self, steps_per_s: f32) -> f32 {
        self.steps_to_rad(steps_per_s) * self.wheel_radius_m
    }

    /// Wheel speed in steps/s for a wheel surface speed in m/s.
    pub fn linear_to_steps(&self, metres_per_s: f32) -> f32 {
        self.rad_to_steps(metres_per_s / self.wheel_radius_m)
    }

    /// Wheel angular speed (rad/s) for a wheel speed in steps/s.
    pub fn steps_to_rad(&self, steps_per_s: f32) -> f32 {
        steps_per_s * TAU / self.steps_per_revolution
    }

    /// Wheel speed in steps/s for an angular speed in rad/s.
    pub fn rad_to_steps(&self, rad_per_s: f32) -> f32 {
        rad_per_s * self.steps_per_revolution / TAU
    }

    /// Top forward speed in m/s (about 0.129 m/s for the E-puck2).
    pub fn top_speed(&self) -> f32 {
        self.steps_to_linear(self.max_wheel_speed_steps)
    }

    /// Top turning rate in rad/s when spinning in place.
    pub fn top_turn_rate(&self) -> f32 {
        2.0 * self.top_speed() / self.axle_length_m
    }

    /// Body twist for the given wheel speeds.
    pub fn wheels_to_twist(&self, wheels: WheelSpeeds) -> Twist {
        let left = self.steps_to_linear(wheels.left);
        let right = self.steps_to_linear(wheels.right);
        Twist {
            v: 0.5 * (left + right),
            w: (right - left) / self.axle_length_m,
        }
    }

    /// Wheel speeds (not saturated) that realise the twist.
    pub fn twist_to_wheels(&self, twist: Twist) -> WheelSpeeds {
        let half = 0.5 * twist.w * self.axle_length_m;
        WheelSpeeds {
            left: self.linear_to_steps(twist.v - half),
            right: self.linear_to_steps(twist.v + half),
        }
    }

    /// Scales both wheels by one factor so neither exceeds the limit.
    ///
    /// Keeping the ratio keeps the direction of travel the caller asked for;
    /// only the speed along it drops. Non-finite input gives a stop.
    pub fn saturate(&self, wheels: WheelSpeeds) -> WheelSpeeds {
        if !(wheels.left.is_finite() && wheels.right.is_finite()) {
            return WheelSpeeds::STOP;
        }
        let largest = wheels.left.abs().max(wheels.right.abs());
        if largest <= self.max_wheel_speed_steps {
            return wheels;
        }
        // Clamped after scaling: the product can round past the limit by a bit, and a
        // command saturated twice (the runtime, then the simulator) must not change.
        let limit = self.max_wheel_speed_steps;
        let k = limit / largest;
        WheelSpeeds {
            left: (wheels.left * k).clamp(-limit, limit),
            right: (wheels.right * k).clamp(-limit, limit),
        }
    }

    /// Saturated wheel speeds for a normalised action (see [`action_to_twist`]).
    pub fn action_to_wheels(&self, action: [f32; 2], projection_distance_m: f32) -> WheelSpeeds {
        self.saturate(self.twist_to_wheels(action_to_twist(
            action,
            self.top_speed(),
            projection_distance_m,
        )))
    }
}

impl Default for Calibration {
    fn default() -> Self {
        Self::E_PUCK2
    }
}

/// Speeds of the left and right wheels in motor steps per second.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct WheelSpeeds {
    pub left: f32,
    pub right: f32,
}

impl WheelSpeeds {
    /// Both wheels stopped.
    pub const STOP: WheelSpeeds = WheelSpeeds {
        left: 0.0,
        right: 0.0,
    };
}

/// Body-frame velocity of a differential-drive robot.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    /// Forward speed in m/s.
    pub v: f32,
    /// Turning rate in rad/s, counter-clockwise positive.
    pub w: f32,
}

/// Twist that moves the point `projection_distance_m` ahead of the axle with the
/// body-frame velocity `u` (x forward, y left).
pub fn planar_to_twist(u: Vec2, projection_distance_m: f32) -> Twist {
    Twist {
        v: u.x,
        w: u.y / projection_distance_m,
    }
}

/// Body-frame velocity of the projected point for a twist; inverse of [`planar_to_twist`].
pub fn twist_to_planar(twist: Twist, projection_distance_m: f32) -> Vec2 {
    Vec2::new(twist.v, twist.w * projection_distance_m)
}

/// Twist for a policy action: the desired body-frame planar velocity of the projected
/// point, each component in [-1, 1] scaled by the top speed. Out-of-range and
/// non-finite components are clamped (NaN becomes 0).
pub fn action_to_twist(action: [f32; 2], top_speed: f32, projection_distance_m: f32) -> Twist {
    let clamp = |a: f32| if a.is_nan() { 0.0 } else { a.clamp(-1.0, 1.0) };
    let u = Vec2::new(clamp(action[0]), clamp(action[1])) * top_speed;
    planar_to_twist(u, projection_distance_m)
}

#[cfg(test)]
mod tests {
    use super::*;

    const C: Calibration = Calibration::E_PUCK2;

    fn close(a: f32, b: f32, tol: f32) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn top_speed_matches_the_datasheet() {
        // 1000 steps/s = one revolution per second = 2 pi r.
        assert!(close(C.top_speed(), TAU * 0.0205, 1e-6));
        assert!(close(C.top_speed(), 0.1288, 1e-3));
    }

    #[test]
    fn straight_line() {
        let t = C.wheels_to_twist(WheelSpeeds {
            left: 500.0,
            right: 500.0,
        });
        assert!(close(t.v, 0.5 * TAU * 0.0205, 1e-6));
        assert_eq!(t.w, 0.0);
    }

    #[test]
    fn spin_in_place() {
        let t = C.wheels_to_twist(WheelSpeeds {
            left: -1000.0,
            right: 1000.0,
        });
        assert!(close(t.v, 0.0, 1e-7));
        // w = 2 v_wheel / axle.
        assert!(close(t.w, 2.0 * C.top_speed() / 0.053, 1e-4));
        assert!(close(t.w, C.top_turn_rate(), 1e-5));
    }

    #[test]
    fn arc_radius_closed_form() {
        // For wheel surface speeds vl, vr: radius R = (axle/2) (vr + vl) / (vr - vl).
        let wheels = WheelSpeeds {
            left: 300.0,
            right: 700.0,
        };
        let t = C.wheels_to_twist(wheels);
        let expected_radius = 0.5 * 0.053 * (700.0 + 300.0) / (700.0 - 300.0);
        assert!(close(t.v / t.w, expected_radius, 1e-5));
        let back = C.twist_to_wheels(t);
        assert!(close(back.left, 300.0, 1e-2) && close(back.right, 700.0, 1e-2));
    }

    #[test]
    fn saturation_keeps_ratio() {
        let s = C.saturate(WheelSpeeds {
            left: 3000.0,
            right: -1500.0,
        });
        assert!(close(s.left, 1000.0, 1e-3));
        assert!(close(s.right, -500.0, 1e-3));
        let inside = WheelSpeeds {
            left: 200.0,
            right: -900.0,
        };
        assert_eq!(C.saturate(inside), inside);
        let nan = C.saturate(WheelSpeeds {
            left: f32::NAN,
            right: 1.0,
        });
        assert_eq!(nan, WheelSpeeds::STOP);
    }

    #[test]
    fn action_maps_to_projected_point_velocity() {
        let l = DEFAULT_PROJECTION_DISTANCE_M;
        let t = action_to_twist([0.5, -0.25], C.top_speed(), l);
        let u = twist_to_planar(t, l);
        assert!(close(u.x, 0.5 * C.top_speed(), 1e-6));
        assert!(close(u.y, -0.25 * C.top_speed(), 1e-6));
        let clamped = action_to_twist([7.0, f32::NAN], C.top_speed(), l);
        assert!(close(clamped.v, C.top_speed(), 1e-6) && clamped.w == 0.0);
        let w = C.action_to_wheels([1.0, 1.0], l);
        assert!(w.left.abs() <= 1000.0 + 1e-3 && w.right.abs() <= 1000.0 + 1e-3);
        assert!(w.right > w.left);
    }

    proptest::proptest! {
        #[test]
        fn saturation_never_exceeds_limit_and_keeps_direction(
            l in -5000.0f32..5000.0, r in -5000.0f32..5000.0
        ) {
            let s = C.saturate(WheelSpeeds { left: l, right: r });
            proptest::prop_assert!(s.left.abs() <= 1000.0 && s.right.abs() <= 1000.0);
            // Saturating again changes nothing, to the bit: the simulator saturates the
            // command a runtime already saturated.
            proptest::prop_assert_eq!(C.saturate(s), s);
            // Same ratio: the cross product of (l, r) and (sl, sr) vanishes.
            let cross = l * s.right - r * s.left;
            proptest::prop_assert!(cross.abs() <= 1e-3 * (l.abs() + r.abs()) * 1000.0 + 1e-3);
            proptest::prop_assert!(l * s.left >= 0.0 && r * s.right >= 0.0);
        }
    }
}
