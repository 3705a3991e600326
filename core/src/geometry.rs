//! Planar geometry: vectors and poses in metres and radians.

use serde::{Deserialize, Serialize};
use std::ops::{Add, AddAssign, Mul, Neg, Sub, SubAssign};

/// A planar vector (metres, or metres per second).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Vec2 {
    pub x: f32,
    pub y: f32,
}

impl Vec2 {
    /// The zero vector.
    pub const ZERO: Vec2 = Vec2 { x: 0.0, y: 0.0 };

    pub const fn new(x: f32, y: f32) -> Self {
        Self { x, y }
    }

    /// Unit vector at angle `theta` (radians, counter-clockwise from +x).
    pub fn from_angle(theta: f32) -> Self {
        let (s, c) = theta.sin_cos();
        Self { x: c, y: s }
    }

    pub fn dot(self, other: Vec2) -> f32 {
        self.x * other.x + self.y * other.y
    }

    /// The z component of the 3-D cross product.
    pub fn cross(self, other: Vec2) -> f32 {
        self.x * other.y - self.y * other.x
    }

    pub fn norm_squared(self) -> f32 {
        self.dot(self)
    }

    pub fn norm(self) -> f32 {
        self.norm_squared().sqrt()
    }

    /// Rotates by `theta` radians counter-clockwise.
    pub fn rotated(self, theta: f32) -> Self {
        let (s, c) = theta.sin_cos();
        self.rotated_by(c, s)
    }

    /// Rotates by the angle whose cosine and sine are given.
    pub fn rotated_by(self, cos: f32, sin: f32) -> Self {
        Self {
            x: cos * self.x - sin * self.y,
            y: sin * self.x + cos * self.y,
        }
    }

    /// This vector scaled to at most `max_norm`, direction kept.
    pub fn clamped_norm(self, max_norm: f32) -> Self {
        let n = self.norm();
        if n > max_norm && n > 0.0 {
            self * (max_norm / n)
        } else {
            self
        }
    }

    pub fn is_finite(self) -> bool {
        self.x.is_finite() && self.y.is_finite()
    }
}

impl Add for Vec2 {
    type Output = Vec2;
    fn add(self, o: Vec2) -> Vec2 {
        Vec2::new(self.x + o.x, self.y + o.y)
    }
}

impl AddAssign for Vec2 {
    fn add_assign(&mut self, o: Vec2) {
        self.x += o.x;
        self.y += o.y;
    }
}

impl Sub for Vec2 {
    type Output = Vec2;
    fn sub(self, o: Vec2) -> Vec2 {
        Vec2::new(self.x - o.x, self.y - o.y)
    }
}

impl SubAssign for Vec2 {
    fn sub_assign(&mut self, o: Vec2) {
        self.x -= o.x;
        self.y -= o.y;
    }
}

impl Mul<f32> for Vec2 {
    type Output = Vec2;
    fn mul(self, k: f32) -> Vec2 {
        Vec2::new(self.x * k, self.y * k)
    }
}

impl Neg for Vec2 {
    type Output = Vec2;
    fn neg(self) -> Vec2 {
        Vec2::new(-self.x, -self.y)
    }
}

/// A planar pose: position in metres and heading in radians (counter-clockwise from +x).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose2 {
    pub position: Vec2,
    pub heading: f32,
}

impl Pose2 {
    pub const fn new(x: f32, y: f32, heading: f32) -> Self {
        Self {
            position: Vec2::new(x, y),
            heading,
        }
    }

    /// Unit vector along the heading.
    pub fn forward(&self) -> Vec2 {
        Vec2::from_angle(self.heading)
    }

    /// A world-frame point expressed in this pose's body frame (x forward, y left).
    pub fn world_to_body_point(&self, p: Vec2) -> Vec2 {
        self.world_to_body_vector(p - self.position)
    }

    /// A world-frame direction expressed in this pose's body frame.
    pub fn world_to_body_vector(&self, v: Vec2) -> Vec2 {
        v.rotated(-self.heading)
    }

    /// A body-frame direction expressed in the world frame.
    pub fn body_to_world_vector(&self, v: Vec2) -> Vec2 {
        v.rotated(self.heading)
    }
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(theta: f32) -> f32 {
    use std::f32::consts::{PI, TAU};
    // Fast path for the common case of a small step past the boundary.
    if theta > -PI && theta <= PI {
        return theta;
    }
    if theta > PI && theta <= PI + TAU {
        return theta - TAU;
    }
    if theta <= -PI && theta > -PI - TAU {
        return theta + TAU;
    }
    let mut t = theta % TAU;
    if t > PI {
        t -= TAU;
    } else if t <= -PI {
        t += TAU;
    }
    t
}

/// A rigid planar motion: rotate by `rotation` about the origin, then translate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigidTransform {
    pub rotation: f32,
    pub translation: Vec2,
}

impl RigidTransform {
    pub fn apply_point(&self, p: Vec2) -> Vec2 {
        p.rotated(self.rotation) + self.translation
    }

    pub fn apply_vector(&self, v: Vec2) -> Vec2 {
        v.rotated(self.rotation)
    }

    pub fn apply_pose(&self, pose: Pose2) -> Pose2 {
        Pose2 {
            position: self.apply_point(pose.position),
            heading: wrap_angle(pose.heading + self.rotation),
        }
    }
}

/// A static obstacle.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Obstacle {
    Circle {
        centre: Vec2,
        radius: f32,
    },
    /// An axis-aligned box.
    Box {
        centre: Vec2,
        half_extents: Vec2,
    },
}

impl Obstacle {
    /// The point of the obstacle's boundary closest to `p` (for a point inside: `p` itself
    /// pushed to the nearest face for boxes, radially for circles).
    pub fn nearest_point(&self, p: Vec2) -> Vec2 {
        match *self {
            Obstacle::Circle { centre, radius } => {
                let d = p - centre;
                let n = d.norm();
                if n < 1e-9 {
                    centre + Vec2::new(radius, 0.0)
                } else {
                    centre + d * (radius / n)
                }
            }
            Obstacle::Box {
                centre,
                half_extents,
            } => {
                let d = p - centre;
                let clamped = Vec2::new(
                    d.x.clamp(-half_extents.x, half_extents.x),
                    d.y.clamp(-half_extents.y, half_extents.y),
                );
                if clamped != d {
                    return centre + clamped;
                }
                // Inside: move to the nearest face.
                let gap_x = half_extents.x - d.x.abs();
                let gap_y = half_extents.y - d.y.abs();
                if gap_x < gap_y {
                    centre + Vec2::new(half_extents.x.copysign(d.x), d.y)
                } else {
                    centre + Vec2::new(d.x, half_extents.y.copysign(d.y))
                }
            }
        }
    }

    /// Cheap test that a disc of radius `r` at `p` cannot touch the obstacle.
    pub fn clear_of(&self, p: Vec2, r: f32) -> bool {
        match *self {
            Obstacle::Circle { centre, radius } => {
                (p - centre).norm_squared() >= (radius + r) * (radius + r)
            }
            Obstacle::Box {
                centre,
                half_extents,
            } => {
                let d = p - centre;
                d.x.abs() >= half_extents.x + r || d.y.abs() >= half_extents.y + r
            }
        }
    }

    /// Whether `p` lies inside the obstacle.
    pub fn contains(&self, p: Vec2) -> bool {
        match *self {
            Obstacle::Circle { centre, radius } => (p - centre).norm_squared() < radius * radius,
            Obstacle::Box {
                centre,
                half_extents,
            } => {
                let d = p - centre;
                d.x.abs() < half_extents.x && d.y.abs() < half_extents.y
            }
        }
    }

    /// Signed distance from `p` to the obstacle's boundary (negative inside).
    pub fn signed_distance(&self, p: Vec2) -> f32 {
        let d = (self.nearest_point(p) - p).norm();
        if self.contains(p) { -d } else { d }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_nearest_point_and_containment() {
        let b = Obstacle::Box {
            centre: Vec2::new(1.0, 0.0),
            half_extents: Vec2::new(0.2, 0.1),
        };
        assert_eq!(b.nearest_point(Vec2::new(0.0, 0.0)), Vec2::new(0.8, 0.0));
        assert_eq!(b.nearest_point(Vec2::new(1.5, 0.5)), Vec2::new(1.2, 0.1));
        assert!(b.contains(Vec2::new(1.05, 0.02)));
        assert_eq!(b.nearest_point(Vec2::new(1.05, 0.08)), Vec2::new(1.05, 0.1));
        assert!(b.signed_distance(Vec2::new(1.05, 0.08)) < 0.0);
    }

    #[test]
    fn body_frame_round_trip() {
        let pose = Pose2::new(1.0, -2.0, 0.7);
        let p = Vec2::new(0.3, 0.4);
        let body = pose.world_to_body_point(p);
        let back = pose.body_to_world_vector(body) + pose.position;
        assert!((back - p).norm() < 1e-6);
        // A point straight ahead is on the body x axis.
        let ahead = pose.position + pose.forward() * 0.5;
        let b = pose.world_to_body_point(ahead);
        assert!((b.x - 0.5).abs() < 1e-6 && b.y.abs() < 1e-6);
    }

    #[test]
    fn wrap_angle_stays_in_range() {
        for k in -20..20 {
            let t = k as f32 * 0.9;
            let w = wrap_angle(t);
            assert!(w > -std::f32::consts::PI - 1e-6 && w <= std::f32::consts::PI + 1e-6);
            assert!((w.sin() - t.sin()).abs() < 1e-4 && (w.cos() - t.cos()).abs() < 1e-4);
        }
    }
}
