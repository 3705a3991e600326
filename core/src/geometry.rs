//! Planar geometry on nalgebra: points, vectors and poses in metres and radians, and the
//! task's static obstacles.
//!
//! Positions are [`Point`]s, displacements and velocities [`Vec2`]s, poses [`Pose2`]s
//! (an [`Isometry2`]: the rotation from the body frame, x forward and y left, to the world
//! frame, then the translation to the axle centre). These are nalgebra's own types, so
//! other Rust robotics code takes them as they are; [`PoseExt`] adds the few names the
//! rest of hcswarm reads poses by.

pub use nalgebra::{Isometry2, Point2, UnitComplex, Vector2};
use serde::{Deserialize, Serialize};

/// A planar vector (metres, or metres per second).
pub type Vec2 = Vector2<f32>;
/// A planar position in metres.
pub type Point = Point2<f32>;
/// A planar pose: body frame to world frame.
pub type Pose2 = Isometry2<f32>;

/// The pose at `(x, y)` with heading `heading` (radians, counter-clockwise from +x).
pub fn pose(x: f32, y: f32, heading: f32) -> Pose2 {
    Isometry2::new(Vec2::new(x, y), heading)
}

/// Unit vector at angle `theta` (radians, counter-clockwise from +x).
pub fn unit_vector(theta: f32) -> Vec2 {
    let (s, c) = theta.sin_cos();
    Vec2::new(c, s)
}

/// How far a pose's rotation `(cos, sin)` may be from unit length (`|re^2 + im^2 - 1|`)
/// and still count as a rotation: float32 round trips stay far below it, a corrupted or
/// hand-built value does not.
pub const ROTATION_TOLERANCE: f32 = 1e-3;

/// Whether both components are finite.
pub fn is_finite(v: &Vec2) -> bool {
    v.x.is_finite() && v.y.is_finite()
}

/// The mean of `points`, or `None` when there are none.
pub fn centroid<'a>(points: impl IntoIterator<Item = &'a Point>) -> Option<Point> {
    let (sum, n) = points
        .into_iter()
        .fold((Vec2::zeros(), 0usize), |(s, n), p| (s + p.coords, n + 1));
    (n > 0).then(|| Point::from(sum / n as f32))
}

/// The names hcswarm reads a [`Pose2`] by.
pub trait PoseExt {
    /// Position of the axle centre.
    fn position(&self) -> Point;
    /// Heading in (-pi, pi].
    fn heading(&self) -> f32;
    /// Unit vector along the heading, in the world frame.
    fn forward(&self) -> Vec2;
    /// Whether every component is finite.
    fn is_finite(&self) -> bool;
    /// Whether it is a pose at all: every component finite and the rotation of unit length
    /// within [`ROTATION_TOLERANCE`]. Nothing repairs a pose that is not: it is refused.
    fn is_valid(&self) -> bool;
}

impl PoseExt for Pose2 {
    fn position(&self) -> Point {
        Point::from(self.translation.vector)
    }

    fn heading(&self) -> f32 {
        self.rotation.angle()
    }

    fn forward(&self) -> Vec2 {
        Vec2::new(self.rotation.re, self.rotation.im)
    }

    fn is_finite(&self) -> bool {
        is_finite(&self.translation.vector)
            && self.rotation.re.is_finite()
            && self.rotation.im.is_finite()
    }

    fn is_valid(&self) -> bool {
        let (re, im) = (self.rotation.re, self.rotation.im);
        self.is_finite() && (re * re + im * im - 1.0).abs() <= ROTATION_TOLERANCE
    }
}

/// A static obstacle.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Obstacle {
    Circle {
        centre: Point,
        radius: f32,
    },
    /// An axis-aligned box.
    Box {
        centre: Point,
        half_extents: Vec2,
    },
}

impl Obstacle {
    /// The point of the obstacle's boundary closest to `p` (for a point inside: `p` itself
    /// pushed to the nearest face for boxes, radially for circles).
    pub fn nearest_point(&self, p: Point) -> Point {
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

    /// Unit normal of the boundary at its point closest to `p`, pointing out of the
    /// obstacle (also when `p` is inside); `None` where no direction is defined (the centre
    /// of a circle).
    pub fn outward_normal(&self, p: Point) -> Option<Vec2> {
        let q = self.nearest_point(p);
        let d = match *self {
            Obstacle::Circle { centre, .. } => p - centre,
            Obstacle::Box { .. } if self.contains(p) => q - p,
            Obstacle::Box { .. } => p - q,
        };
        let n = d.norm();
        (n > 1e-9).then(|| d / n)
    }

    /// Cheap test that a disc of radius `r` at `p` cannot touch the obstacle.
    pub fn clear_of(&self, p: Point, r: f32) -> bool {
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
    pub fn contains(&self, p: Point) -> bool {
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
    pub fn signed_distance(&self, p: Point) -> f32 {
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
            centre: Point::new(1.0, 0.0),
            half_extents: Vec2::new(0.2, 0.1),
        };
        assert_eq!(b.nearest_point(Point::new(0.0, 0.0)), Point::new(0.8, 0.0));
        assert_eq!(b.nearest_point(Point::new(1.5, 0.5)), Point::new(1.2, 0.1));
        assert!(b.contains(Point::new(1.05, 0.02)));
        assert_eq!(
            b.nearest_point(Point::new(1.05, 0.08)),
            Point::new(1.05, 0.1)
        );
        assert!(b.signed_distance(Point::new(1.05, 0.08)) < 0.0);
        // Outward normals, from outside and from inside.
        assert_eq!(
            b.outward_normal(Point::new(0.5, 0.0)),
            Some(Vec2::new(-1.0, 0.0))
        );
        assert_eq!(
            b.outward_normal(Point::new(1.05, 0.08)),
            Some(Vec2::new(0.0, 1.0))
        );
        let c = Obstacle::Circle {
            centre: Point::new(0.0, 0.0),
            radius: 0.2,
        };
        assert_eq!(c.outward_normal(Point::new(0.0, 0.0)), None);
        assert_eq!(
            c.outward_normal(Point::new(0.0, -0.1)),
            Some(Vec2::new(0.0, -1.0))
        );
    }

    #[test]
    fn pose_names_and_body_frame_round_trip() {
        let pose = pose(1.0, -2.0, 0.7);
        assert_eq!(pose.position(), Point::new(1.0, -2.0));
        assert!((pose.heading() - 0.7).abs() < 1e-6);
        assert!((pose.forward() - unit_vector(0.7)).norm() < 1e-6);
        let p = Point::new(0.3, 0.4);
        let body = pose.inverse_transform_point(&p);
        assert!((pose.transform_point(&body) - p).norm() < 1e-6);
        // A point straight ahead is on the body x axis.
        let ahead = pose.position() + pose.forward() * 0.5;
        let b = pose.inverse_transform_point(&ahead);
        assert!((b.x - 0.5).abs() < 1e-6 && b.y.abs() < 1e-6);
        // Headings come back wrapped to (-pi, pi].
        assert!(
            (super::pose(0.0, 0.0, 4.0).heading() - (4.0 - std::f32::consts::TAU)).abs() < 1e-5
        );
        assert!(!Pose2::new(Vec2::new(f32::NAN, 0.0), 0.0).is_finite());
        assert!(pose.is_valid());
        let stretched = Isometry2::from_parts(
            nalgebra::Translation2::new(0.0, 0.0),
            UnitComplex::new_unchecked(nalgebra::Complex::new(1.01, 0.0)),
        );
        assert!(stretched.is_finite() && !stretched.is_valid());
        let half_nan = Isometry2::from_parts(
            nalgebra::Translation2::new(0.0, 0.0),
            UnitComplex::new_unchecked(nalgebra::Complex::new(1.0, f32::NAN)),
        );
        assert!(!half_nan.is_valid());
    }

    #[test]
    fn centroid_of_points() {
        assert_eq!(centroid(&[]), None);
        let pts = [
            Point::new(0.0, 0.0),
            Point::new(1.0, 0.0),
            Point::new(0.5, 3.0),
        ];
        assert_eq!(centroid(&pts), Some(Point::new(0.5, 1.0)));
    }
}
