//! The safety filter's constraints as docs/safety.md states them, written without looking
//! at the filter's code, and an exact solver for the 2-D QP they make.

use hcswarm_core::{Obstacle, Pose2, PoseExt, Vec2};
use hcswarm_safety::{SafetyConfig, SafetyInput};

/// One barrier constraint `g . u >= -rhs` on the projected point's velocity `u` (m/s).
#[derive(Clone, Copy, Debug)]
pub struct Barrier {
    pub g: Vec2,
    pub rhs: f32,
    /// The barrier `h` is already negative (the robot is inside a safety distance).
    pub violated: bool,
}

/// Every barrier of the filter's QP for `input`, cooperative neighbours assumed.
pub fn barriers(c: &SafetyConfig, input: &SafetyInput<'_>) -> Vec<Barrier> {
    let l = c.projection_distance_m;
    let proj = |pose: &Pose2| pose.position() + pose.forward() * l;
    let p = proj(&input.pose);
    let gamma = c.barrier_gain;
    let mut out = Vec::new();
    let mut add = |g: Vec2, h: f32, share: f32| {
        out.push(Barrier {
            g,
            rhs: share * gamma * h,
            violated: h < 0.0,
        })
    };
    let ds = 2.0 * (c.body_radius_m + l) + c.margin_m;
    let body = 2.0 * c.body_radius_m + 0.5 * c.margin_m;
    let f = input.pose.forward();
    for n in input.neighbours {
        // Axle centres inside the pair distance: a barrier on them, moving with f (f . u);
        // once the projected points have crossed, it replaces the projected points' barrier.
        let dc = input.pose.position() - n.pose.position();
        let d = p - proj(&n.pose);
        if dc.norm() < ds {
            let along = f.dot(&dc);
            if along.abs() > 1e-6 {
                let h = dc.norm_squared() - body * body;
                add(f * (2.0 * along), h, c.cooperative_share);
            }
            if d.dot(&dc) < 0.0 {
                continue;
            }
        }
        add(d * 2.0, d.norm_squared() - ds * ds, c.cooperative_share);
    }
    let dobj = c.body_radius_m + l + 0.5 * c.margin_m;
    for o in input.obstacles {
        match *o {
            Obstacle::Circle { centre, radius } => {
                let d = p - centre;
                let reach = radius + dobj;
                add(d * 2.0, d.norm_squared() - reach * reach, 1.0);
            }
            Obstacle::Box { .. } => {
                // Linear in the signed distance; the normal points out of the box.
                let q = o.nearest_point(p);
                let normal = if o.contains(p) { q - p } else { p - q };
                add(normal.normalize(), o.signed_distance(p) - dobj, 1.0);
            }
        }
    }
    if let Some(a) = input.arena {
        add(Vec2::new(-1.0, 0.0), a.max.x - p.x - dobj, 1.0);
        add(Vec2::new(1.0, 0.0), p.x - a.min.x - dobj, 1.0);
        add(Vec2::new(0.0, -1.0), a.max.y - p.y - dobj, 1.0);
        add(Vec2::new(0.0, 1.0), p.y - a.min.y - dobj, 1.0);
    }
    out
}

/// Whether `u` keeps every barrier that holds (to `tol` m/s along each unit normal) and
/// stays within the speed bound.
pub fn admissible(barriers: &[Barrier], u: Vec2, max_speed: f32, tol: f32) -> bool {
    u.norm() <= max_speed * (1.0 + 1e-5)
        && barriers
            .iter()
            .filter(|b| !b.violated)
            .all(|b| b.g.dot(&u) / b.g.norm() >= -b.rhs / b.g.norm() - tol)
}

/// Whether some admissible velocity strictly increases every violated barrier, by a search
/// over 720 directions and 40 speeds.
pub fn escape_exists(barriers: &[Barrier], max_speed: f32) -> bool {
    (0..720).any(|k| {
        let dir = hcswarm_core::unit_vector(k as f32 * std::f32::consts::TAU / 720.0);
        (1..=40).any(|m| {
            let u = dir * (max_speed * m as f32 / 40.0);
            admissible(barriers, u, max_speed, 0.0)
                && barriers
                    .iter()
                    .filter(|b| b.violated)
                    .all(|b| b.g.dot(&u) > 1e-4 * b.g.norm() * max_speed)
        })
    })
}

/// Exact minimiser of `|u - u0|^2` over `g_i . u >= -rhs_i`, `|u| <= s`, by enumerating
/// the candidate optima of a 2-D QP (unconstrained point, one or two active constraints).
pub fn exact_qp(barriers: &[Barrier], u0: Vec2, s: f32) -> Option<Vec2> {
    let cons: Vec<(Vec2, f64)> = barriers
        .iter()
        .map(|b| {
            let n = b.g.norm();
            (b.g / n, (b.rhs / n) as f64)
        })
        .collect();
    let feasible = |u: Vec2| {
        u.norm() <= s * (1.0 + 1e-5) && cons.iter().all(|(a, b)| (a.dot(&u) as f64) >= -b - 1e-6)
    };
    let mut candidates = vec![u0, u0.cap_magnitude(s)];
    for (i, (a, b)) in cons.iter().enumerate() {
        // Projection onto the line a . u = -b.
        let t = -*b as f32 - a.dot(&u0);
        candidates.push(u0 + *a * t);
        // The line's intersections with the speed circle.
        let foot = *a * (-*b as f32);
        let rem = s * s - foot.norm_squared();
        if rem >= 0.0 {
            let tangent = Vec2::new(-a.y, a.x) * rem.sqrt();
            candidates.push(foot + tangent);
            candidates.push(foot - tangent);
        }
        for (a2, b2) in &cons[i + 1..] {
            let det = a.perp(a2);
            if det.abs() > 1e-9 {
                let (r1, r2) = (-*b as f32, -*b2 as f32);
                candidates.push(Vec2::new(
                    (r1 * a2.y - r2 * a.y) / det,
                    (a.x * r2 - a2.x * r1) / det,
                ));
            }
        }
    }
    candidates
        .into_iter()
        .filter(|u| feasible(*u))
        .min_by(|x, y| (*x - u0).norm().total_cmp(&(*y - u0).norm()))
}
