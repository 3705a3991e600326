//! The one observation encoder: percept in, flat egocentric observation out.
//!
//! Trainer, simulator node and robot runtime all call [`encode_observation`], so a policy
//! sees the same numbers in training and on the floor. The layout is versioned by
//! [`OBSERVATION_LAYOUT_VERSION`]; bundles record it and the policy server refuses a bundle
//! whose version or size differs from the runtime's.
//!
//! # Layout version 1
//!
//! Every vector is expressed in the robot's body frame (x forward, y left), so rotating and
//! translating the whole world leaves the observation unchanged. `R` is the sensing radius,
//! `A` the arena half-extent, `vmax` the top speed and `wmax` the top turning rate.
//!
//! | index | field |
//! |---|---|
//! | 0 | own forward speed `v / vmax` |
//! | 1 | own turning rate `w / wmax` |
//! | 2, 3 | arena centre, `(x, y) / A` |
//! | 4, 5 | nearest wall point, `(x, y) / R`, norm clamped to 1 |
//! | 6 + 5j .. 10 + 5j | neighbour slot j < [`K_NEIGHBOURS`], nearest first: `present, x / R, y / R, vx / vmax, vy / vmax` (velocity relative to own); all zero when absent or beyond `R` |
//!
//! Then the task's fields, from index [`COMMON_OBSERVATION_SIZE`]:
//!
//! - Predator-Prey: `visible, x / R, y / R, vx / vmax, vy / vmax` of the prey (zero when not visible or beyond `R`).
//! - Rendezvous: nothing.
//! - Navigation: target centre `(x, y) / A`; `inside` (1 when within the target radius);
//!   then [`K_OBSTACLES`] obstacle slots, nearest first: `present, x / R, y / R` of the
//!   obstacle's closest surface point (zero when beyond `R`).

use crate::geometry::{Point, Pose2, PoseExt};
use crate::kinematics::Calibration;
use crate::percept::Percept;
use crate::task::Task;
use serde::{Deserialize, Serialize};

/// Version of the observation layout documented in this module.
pub const OBSERVATION_LAYOUT_VERSION: u32 = 1;
/// Neighbour slots in an observation.
pub const K_NEIGHBOURS: usize = 4;
/// Obstacle slots in a Navigation observation.
pub const K_OBSTACLES: usize = 2;
/// Fields of one neighbour slot.
pub const NEIGHBOUR_FIELDS: usize = 5;
/// Size of the part every task shares.
pub const COMMON_OBSERVATION_SIZE: usize = 6 + K_NEIGHBOURS * NEIGHBOUR_FIELDS;
/// Observation size for Predator-Prey.
pub const PREDATOR_PREY_OBSERVATION_SIZE: usize = COMMON_OBSERVATION_SIZE + 5;
/// Observation size for Rendezvous.
pub const RENDEZVOUS_OBSERVATION_SIZE: usize = COMMON_OBSERVATION_SIZE;
/// Observation size for Navigation.
pub const NAVIGATION_OBSERVATION_SIZE: usize = COMMON_OBSERVATION_SIZE + 3 + 3 * K_OBSTACLES;

/// Observation size of a task under layout [`OBSERVATION_LAYOUT_VERSION`].
pub const fn observation_size(task: Task) -> usize {
    match task {
        Task::PredatorPrey => PREDATOR_PREY_OBSERVATION_SIZE,
        Task::Rendezvous => RENDEZVOUS_OBSERVATION_SIZE,
        Task::Navigation => NAVIGATION_OBSERVATION_SIZE,
    }
}

/// Scales the encoder divides by; part of a task's parameters and of a bundle's manifest.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EncoderConfig {
    /// Sensing radius in metres: neighbours, prey and obstacles farther away are masked.
    pub sensing_radius_m: f32,
    /// Half the side of the square arena, in metres.
    pub arena_half_extent_m: f32,
    /// Top forward speed in m/s.
    pub top_speed: f32,
    /// Top turning rate in rad/s.
    pub top_turn_rate: f32,
}

impl EncoderConfig {
    /// Scales for an E-puck2 with the given sensing radius and arena.
    pub fn new(sensing_radius_m: f32, arena_half_extent_m: f32, calibration: &Calibration) -> Self {
        Self {
            sensing_radius_m,
            arena_half_extent_m,
            top_speed: calibration.top_speed(),
            top_turn_rate: calibration.top_turn_rate(),
        }
    }
}

/// A caller passed an output buffer of the wrong length.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("observation buffer holds {got} values, task {task} needs {expected}")]
pub struct ObservationSizeMismatch {
    pub task: Task,
    pub expected: usize,
    pub got: usize,
}

/// Writes the observation of `percept` for `task` into `out`, which must hold exactly
/// [`observation_size`]`(task)` values.
pub fn encode_observation(
    task: Task,
    config: &EncoderConfig,
    percept: &Percept,
    out: &mut [f32],
) -> Result<(), ObservationSizeMismatch> {
    let expected = observation_size(task);
    if out.len() != expected {
        return Err(ObservationSizeMismatch {
            task,
            expected,
            got: out.len(),
        });
    }
    out.fill(0.0);
    let frame = percept.pose;
    let here = frame.position();
    let inv_r = 1.0 / config.sensing_radius_m;
    let inv_a = 1.0 / config.arena_half_extent_m;
    let inv_v = 1.0 / config.top_speed;
    let r2 = config.sensing_radius_m * config.sensing_radius_m;
    let own_velocity = percept.world_velocity();

    out[0] = percept.twist.v * inv_v;
    out[1] = percept.twist.w / config.top_turn_rate;
    let centre = frame.inverse_transform_point(&percept.arena_centre) * inv_a;
    out[2] = centre.x;
    out[3] = centre.y;
    let wall = (frame
        .inverse_transform_point(&percept.nearest_wall_point)
        .coords
        * inv_r)
        .cap_magnitude(1.0);
    out[4] = wall.x;
    out[5] = wall.y;

    let nearest: [Option<usize>; K_NEIGHBOURS] = nearest_in_range(
        percept
            .neighbours
            .iter()
            .map(|n| (n.pose.position() - here).norm_squared()),
        r2,
    );
    for (slot, idx) in nearest.into_iter().map_while(|i| i).enumerate() {
        let n = &percept.neighbours[idx];
        let p = frame.inverse_transform_point(&n.pose.position()) * inv_r;
        let v = frame.inverse_transform_vector(&(n.velocity - own_velocity)) * inv_v;
        let base = 6 + slot * NEIGHBOUR_FIELDS;
        out[base..base + NEIGHBOUR_FIELDS].copy_from_slice(&[1.0, p.x, p.y, v.x, v.y]);
    }

    let task_fields = &mut out[COMMON_OBSERVATION_SIZE..];
    match task {
        Task::Rendezvous => {}
        Task::PredatorPrey => {
            if let Some(prey) = percept.prey
                && (prey.position - here).norm_squared() <= r2
            {
                let p = frame.inverse_transform_point(&prey.position) * inv_r;
                let v = frame.inverse_transform_vector(&(prey.velocity - own_velocity)) * inv_v;
                task_fields.copy_from_slice(&[1.0, p.x, p.y, v.x, v.y]);
            }
        }
        Task::Navigation => {
            if let Some(target) = percept.target {
                let p = frame.inverse_transform_point(&target.centre) * inv_a;
                let inside = (target.centre - here).norm_squared() <= target.radius * target.radius;
                task_fields[0] = p.x;
                task_fields[1] = p.y;
                task_fields[2] = if inside { 1.0 } else { 0.0 };
            }
            let nearest: [Option<usize>; K_OBSTACLES] = nearest_in_range(
                percept
                    .obstacles
                    .iter()
                    .map(|o| (o.nearest_point - here).norm_squared()),
                r2,
            );
            for (slot, idx) in nearest.into_iter().map_while(|i| i).enumerate() {
                let p =
                    frame.inverse_transform_point(&percept.obstacles[idx].nearest_point) * inv_r;
                let base = 3 + slot * 3;
                task_fields[base..base + 3].copy_from_slice(&[1.0, p.x, p.y]);
            }
        }
    }
    Ok(())
}

/// Convenience: the observation of `percept` as a new vector.
pub fn encode_observation_vec(task: Task, config: &EncoderConfig, percept: &Percept) -> Vec<f32> {
    let mut out = vec![0.0; observation_size(task)];
    encode_observation(task, config, percept, &mut out).expect("buffer sized from the layout");
    out
}

/// Indices of the `K` smallest squared distances not above `r2`, nearest first
/// (insertion into a short sorted list: K is tiny). NaN distances never qualify.
fn nearest_in_range<const K: usize>(
    distances: impl Iterator<Item = f32>,
    r2: f32,
) -> [Option<usize>; K] {
    let mut best: [(f32, Option<usize>); K] = [(f32::INFINITY, None); K];
    for (idx, d2) in distances.enumerate() {
        if d2.is_nan() || d2 > r2 || d2 >= best[K - 1].0 {
            continue;
        }
        let mut slot = K - 1;
        while slot > 0 && best[slot - 1].0 > d2 {
            best[slot] = best[slot - 1];
            slot -= 1;
        }
        best[slot] = (d2, Some(idx));
    }
    best.map(|(_, idx)| idx)
}

/// One robot in the global state.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GlobalRobot {
    pub pose: Pose2,
    pub twist: crate::kinematics::Twist,
}

/// Size of the centralised critic's global state for `n_agents` robots.
///
/// Layout: per robot `x / A, y / A, cos(heading), sin(heading), v / vmax, w / wmax`
/// (positions relative to the arena centre); for Predator-Prey the prey's
/// `x / A, y / A, vx / vmax, vy / vmax`; last, the elapsed fraction of the episode limit.
pub const fn global_state_size(task: Task, n_agents: usize) -> usize {
    let extra = match task {
        Task::PredatorPrey => 4,
        Task::Rendezvous | Task::Navigation => 0,
    };
    6 * n_agents + extra + 1
}

/// Writes the global state (see [`global_state_size`]) into `out`.
pub fn encode_global_state(
    task: Task,
    config: &EncoderConfig,
    arena_centre: Point,
    robots: &[GlobalRobot],
    prey: Option<crate::percept::TrackPercept>,
    time_fraction: f32,
    out: &mut [f32],
) -> Result<(), ObservationSizeMismatch> {
    let expected = global_state_size(task, robots.len());
    if out.len() != expected {
        return Err(ObservationSizeMismatch {
            task,
            expected,
            got: out.len(),
        });
    }
    let inv_a = 1.0 / config.arena_half_extent_m;
    let inv_v = 1.0 / config.top_speed;
    for (chunk, r) in out.chunks_exact_mut(6).zip(robots) {
        let p = (r.pose.position() - arena_centre) * inv_a;
        let (c, s) = (r.pose.rotation.re, r.pose.rotation.im);
        chunk.copy_from_slice(&[
            p.x,
            p.y,
            c,
            s,
            r.twist.v * inv_v,
            r.twist.w / config.top_turn_rate,
        ]);
    }
    let rest = &mut out[6 * robots.len()..];
    if task == Task::PredatorPrey {
        let prey = prey.unwrap_or_default();
        let p = (prey.position - arena_centre) * inv_a;
        let v = prey.velocity * inv_v;
        rest[..4].copy_from_slice(&[p.x, p.y, v.x, v.y]);
    }
    *rest.last_mut().expect("layout ends with the time fraction") = time_fraction;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Isometry2, Vec2, pose};
    use crate::kinematics::Twist;
    use crate::percept::{NeighbourPercept, ObstaclePercept, TargetPercept, TrackPercept};

    fn config() -> EncoderConfig {
        EncoderConfig::new(0.8, 1.0, &Calibration::E_PUCK2)
    }

    fn scene() -> Percept {
        let neighbour = |x, y, h, vx, vy| NeighbourPercept {
            pose: pose(x, y, h),
            velocity: Vec2::new(vx, vy),
        };
        Percept {
            pose: pose(0.2, -0.1, 0.6),
            twist: Twist { v: 0.08, w: -1.2 },
            neighbours: vec![
                neighbour(0.5, 0.3, 1.0, 0.01, 0.02),
                neighbour(-0.3, -0.4, -2.0, -0.05, 0.0),
                neighbour(0.25, -0.05, 0.3, 0.0, 0.1),
                neighbour(0.9, 0.9, 0.0, 0.0, 0.0), // beyond 0.8 m
                neighbour(0.0, 0.2, 2.5, 0.03, -0.03),
                neighbour(0.6, -0.6, 1.5, 0.0, 0.0),
            ],
            arena_centre: Point::origin(),
            nearest_wall_point: Point::new(0.2, -1.0),
            prey: Some(TrackPercept {
                position: Point::new(-0.2, 0.3),
                velocity: Vec2::new(0.05, 0.0),
            }),
            target: Some(TargetPercept {
                centre: Point::new(0.0, 0.7),
                radius: 0.25,
            }),
            obstacles: vec![
                ObstaclePercept {
                    nearest_point: Point::new(-0.2, 0.1),
                },
                ObstaclePercept {
                    nearest_point: Point::new(0.3, 0.05),
                },
                ObstaclePercept {
                    nearest_point: Point::new(0.9, 0.9),
                },
            ],
            ir_proximity: None,
        }
    }

    fn transformed(p: &Percept, t: &Isometry2<f32>) -> Percept {
        let mut q = p.clone();
        q.pose = t * p.pose;
        for n in &mut q.neighbours {
            n.pose = t * n.pose;
            n.velocity = t.transform_vector(&n.velocity);
        }
        q.arena_centre = t.transform_point(&p.arena_centre);
        q.nearest_wall_point = t.transform_point(&p.nearest_wall_point);
        if let Some(prey) = &mut q.prey {
            prey.position = t.transform_point(&prey.position);
            prey.velocity = t.transform_vector(&prey.velocity);
        }
        if let Some(target) = &mut q.target {
            target.centre = t.transform_point(&target.centre);
        }
        for o in &mut q.obstacles {
            o.nearest_point = t.transform_point(&o.nearest_point);
        }
        q
    }

    #[test]
    fn sizes_match_published_constants() {
        for task in Task::ALL {
            let obs = encode_observation_vec(task, &config(), &scene());
            assert_eq!(obs.len(), observation_size(task));
        }
        assert_eq!(RENDEZVOUS_OBSERVATION_SIZE, 26);
        assert_eq!(PREDATOR_PREY_OBSERVATION_SIZE, 31);
        assert_eq!(NAVIGATION_OBSERVATION_SIZE, 35);
        let mut short = vec![0.0; 10];
        let err =
            encode_observation(Task::Navigation, &config(), &scene(), &mut short).unwrap_err();
        assert_eq!(err.expected, 35);
    }

    #[test]
    fn rigid_motion_of_the_world_leaves_observations_unchanged() {
        let base = scene();
        for (rotation, tx, ty) in [
            (0.0, 3.0, -2.0),
            (1.3, 0.0, 0.0),
            (-2.9, -5.0, 7.5),
            (3.0, 0.1, 0.2),
        ] {
            let t = Isometry2::new(Vec2::new(tx, ty), rotation);
            let moved = transformed(&base, &t);
            for task in Task::ALL {
                let a = encode_observation_vec(task, &config(), &base);
                let b = encode_observation_vec(task, &config(), &moved);
                for (i, (x, y)) in a.iter().zip(&b).enumerate() {
                    assert!(
                        (x - y).abs() < 1e-4,
                        "{task} field {i}: {x} vs {y} under {t:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn neighbours_are_nearest_first_and_out_of_range_masked() {
        let obs = encode_observation_vec(Task::Rendezvous, &config(), &scene());
        let slots: Vec<&[f32]> = obs[6..].chunks(NEIGHBOUR_FIELDS).collect();
        assert_eq!(slots.len(), K_NEIGHBOURS);
        let dists: Vec<f32> = slots
            .iter()
            .map(|s| (s[1] * s[1] + s[2] * s[2]).sqrt())
            .collect();
        assert!(slots.iter().all(|s| s[0] == 1.0));
        assert!(dists.windows(2).all(|w| w[0] <= w[1]), "{dists:?}");
        assert!(dists.iter().all(|&d| d <= 1.0));
        // The nearest is the neighbour at (0.25, -0.05): 0.071 m away.
        assert!((dists[0] - 0.0707 / 0.8).abs() < 1e-3);

        // With only far neighbours, every slot is zero.
        let mut lonely = scene();
        lonely.neighbours.retain(|n| n.pose.position().x > 0.85);
        let obs = encode_observation_vec(Task::Rendezvous, &config(), &lonely);
        assert!(obs[6..].iter().all(|&x| x == 0.0));
    }

    #[test]
    fn prey_beyond_range_is_masked() {
        let mut p = scene();
        let seen = encode_observation_vec(Task::PredatorPrey, &config(), &p);
        assert_eq!(seen[COMMON_OBSERVATION_SIZE], 1.0);
        p.prey.as_mut().unwrap().position = Point::new(1.5, 1.5);
        let hidden = encode_observation_vec(Task::PredatorPrey, &config(), &p);
        assert!(hidden[COMMON_OBSERVATION_SIZE..].iter().all(|&x| x == 0.0));
        p.prey = None;
        let none = encode_observation_vec(Task::PredatorPrey, &config(), &p);
        assert_eq!(hidden, none);
    }

    #[test]
    fn navigation_fields() {
        let obs = encode_observation_vec(Task::Navigation, &config(), &scene());
        let f = &obs[COMMON_OBSERVATION_SIZE..];
        assert_eq!(f[2], 0.0, "robot is not inside the target");
        // Two of three obstacles are in range; the nearer one, (0.3, 0.05), comes first.
        assert_eq!((f[3], f[6]), (1.0, 1.0));
        let d0 = (f[4] * f[4] + f[5] * f[5]).sqrt() * 0.8;
        assert!((d0 - (0.1f32 * 0.1 + 0.15 * 0.15).sqrt()).abs() < 1e-4);
    }

    #[test]
    fn global_state_layout() {
        let robots = [
            GlobalRobot {
                pose: pose(0.5, -0.5, 0.0),
                twist: Twist { v: 0.1, w: 0.0 },
            },
            GlobalRobot {
                pose: pose(-0.2, 0.1, 1.57),
                twist: Twist::default(),
            },
        ];
        let mut out = vec![0.0; global_state_size(Task::PredatorPrey, 2)];
        encode_global_state(
            Task::PredatorPrey,
            &config(),
            Point::origin(),
            &robots,
            None,
            0.25,
            &mut out,
        )
        .unwrap();
        assert_eq!(out.len(), 6 * 2 + 4 + 1);
        assert_eq!(&out[..3], &[0.5, -0.5, 1.0]);
        assert_eq!(*out.last().unwrap(), 0.25);
    }
}
