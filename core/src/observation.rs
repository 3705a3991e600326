//! The one observation encoder: percept in, flat egocentric observation out; and its
//! inverse for scripted policies and tests.
//!
//! Trainer, simulator node and robot runtime all call [`encode_observation`], so a policy
//! sees the same numbers in training and on the floor. The layout is versioned by
//! [`OBSERVATION_LAYOUT_VERSION`]; bundles record it and the policy server refuses a bundle
//! whose version or size differs from the runtime's.
//!
//! # Layout version 2
//!
//! Every vector is expressed in the robot's body frame (x forward, y left), so rotating and
//! translating the whole world leaves the observation unchanged, and nothing is absolute: no
//! field says where the arena centre is, so a team cannot meet there by convention. `R` is
//! the sensing radius, `A` the arena half-extent, `vmax` the top speed and `wmax` the top
//! turning rate. Velocities are finite differences of measured poses
//! ([`crate::velocity`]), as motion capture gives them, never commanded twists.
//!
//! | index | field |
//! |---|---|
//! | 0 | own forward speed `v / vmax` |
//! | 1 | own turning rate `w / wmax` |
//! | 2, 3, 4 | nearest wall point: `present, x / R, y / R`; all zero when the wall is beyond `R` |
//! | 5 + 5j .. 9 + 5j | neighbour slot j < [`K_NEIGHBOURS`], nearest first: `present, x / R, y / R, vx / vmax, vy / vmax` (velocity relative to own); all zero when absent or beyond `R` |
//!
//! Then the task's fields, from index [`COMMON_OBSERVATION_SIZE`]:
//!
//! - Predator-Prey: `visible, x / R, y / R, vx / vmax, vy / vmax` of the prey (velocity
//!   relative to own; zero when not visible or beyond `R`).
//! - Rendezvous: nothing.
//! - Navigation: target centre `(x, y) / A`; `inside` (1 when within the target radius);
//!   then [`K_OBSTACLES`] obstacle slots, nearest first: `present, x / R, y / R` of the
//!   obstacle's closest surface point (zero when beyond `R`).

use crate::geometry::{Pose2, PoseExt, Vec2};
use crate::kinematics::Calibration;
use crate::percept::Percept;
use crate::task::Task;
use serde::{Deserialize, Serialize};

/// Version of the observation layout documented in this module.
pub const OBSERVATION_LAYOUT_VERSION: u32 = 2;
/// Neighbour slots in an observation.
pub const K_NEIGHBOURS: usize = 6;
/// Obstacle slots in a Navigation observation.
pub const K_OBSTACLES: usize = 2;
/// Fields of one neighbour slot.
pub const NEIGHBOUR_FIELDS: usize = 5;
/// Size of the part every task shares.
pub const COMMON_OBSERVATION_SIZE: usize = 5 + K_NEIGHBOURS * NEIGHBOUR_FIELDS;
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
    /// Sensing radius in metres: neighbours, prey, walls and obstacles farther away are masked.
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
    let own_velocity = percept.velocity;

    out[0] = percept.twist.v * inv_v;
    out[1] = percept.twist.w / config.top_turn_rate;
    if (percept.nearest_wall_point - here).norm_squared() <= r2 {
        let wall = frame.inverse_transform_point(&percept.nearest_wall_point) * inv_r;
        out[2..5].copy_from_slice(&[1.0, wall.x, wall.y]);
    }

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
        let base = 5 + slot * NEIGHBOUR_FIELDS;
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

/// Something a robot sees in its observation, in its body frame (x forward, y left).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SeenTrack {
    /// Displacement from the robot's axle centre, metres.
    pub position: Vec2,
    /// Velocity relative to the robot's own, m/s.
    pub velocity: Vec2,
}

/// The Navigation target as observed.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SeenTarget {
    /// Displacement of the target centre from the robot, metres.
    pub centre: Vec2,
    /// Whether the robot is inside the target region.
    pub inside: bool,
}

/// An observation read back into named body-frame quantities: exactly what a learned actor
/// sees, for scripted policies that must see no more (and for tests of the layout).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ObservationView {
    /// Own forward speed, m/s.
    pub forward_speed: f32,
    /// Own turning rate, rad/s.
    pub turn_rate: f32,
    /// Nearest wall point within sensing range.
    pub wall: Option<Vec2>,
    /// Neighbours within sensing range, nearest first, at most [`K_NEIGHBOURS`].
    pub neighbours: Vec<SeenTrack>,
    /// The prey, when in sight (Predator-Prey).
    pub prey: Option<SeenTrack>,
    /// The target (Navigation).
    pub target: Option<SeenTarget>,
    /// Closest surface points of obstacles within range, nearest first (Navigation).
    pub obstacles: Vec<Vec2>,
}

/// Reads an observation of `task` back into an [`ObservationView`]; the inverse of
/// [`encode_observation`] for everything the layout keeps.
pub fn decode_observation(
    task: Task,
    config: &EncoderConfig,
    obs: &[f32],
) -> Result<ObservationView, ObservationSizeMismatch> {
    let expected = observation_size(task);
    if obs.len() != expected {
        return Err(ObservationSizeMismatch {
            task,
            expected,
            got: obs.len(),
        });
    }
    let r = config.sensing_radius_m;
    let a = config.arena_half_extent_m;
    let v = config.top_speed;
    let track = |f: &[f32]| {
        (f[0] > 0.5).then(|| SeenTrack {
            position: Vec2::new(f[1], f[2]) * r,
            velocity: Vec2::new(f[3], f[4]) * v,
        })
    };
    let mut view = ObservationView {
        forward_speed: obs[0] * v,
        turn_rate: obs[1] * config.top_turn_rate,
        wall: (obs[2] > 0.5).then(|| Vec2::new(obs[3], obs[4]) * r),
        neighbours: obs[5..COMMON_OBSERVATION_SIZE]
            .chunks_exact(NEIGHBOUR_FIELDS)
            .map_while(track)
            .collect(),
        ..ObservationView::default()
    };
    let fields = &obs[COMMON_OBSERVATION_SIZE..];
    match task {
        Task::Rendezvous => {}
        Task::PredatorPrey => view.prey = track(fields),
        Task::Navigation => {
            view.target = Some(SeenTarget {
                centre: Vec2::new(fields[0], fields[1]) * a,
                inside: fields[2] > 0.5,
            });
            view.obstacles = fields[3..]
                .chunks_exact(3)
                .map_while(|f| (f[0] > 0.5).then(|| Vec2::new(f[1], f[2]) * r))
                .collect();
        }
    }
    Ok(view)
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
/// (world frame, origin at the arena centre, true twists); for Predator-Prey the prey's
/// `x / A, y / A, vx / vmax, vy / vmax`; for Navigation the target centre `x / A, y / A`;
/// last, the elapsed fraction of the episode limit.
pub const fn global_state_size(task: Task, n_agents: usize) -> usize {
    let extra = match task {
        Task::PredatorPrey => 4,
        Task::Navigation => 2,
        Task::Rendezvous => 0,
    };
    6 * n_agents + extra + 1
}

/// Writes the global state (see [`global_state_size`]) into `out`.
pub fn encode_global_state(
    task: Task,
    config: &EncoderConfig,
    robots: &[GlobalRobot],
    prey: Option<crate::percept::TrackPercept>,
    target: Option<crate::percept::TargetPercept>,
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
        let p = r.pose.translation.vector * inv_a;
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
    match task {
        Task::PredatorPrey => {
            let prey = prey.unwrap_or_default();
            let p = prey.position.coords * inv_a;
            let v = prey.velocity * inv_v;
            rest[..4].copy_from_slice(&[p.x, p.y, v.x, v.y]);
        }
        Task::Navigation => {
            let t = target.unwrap_or_default().centre.coords * inv_a;
            rest[..2].copy_from_slice(&[t.x, t.y]);
        }
        Task::Rendezvous => {}
    }
    *rest.last_mut().expect("layout ends with the time fraction") = time_fraction;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Isometry2, Point, Vec2, pose};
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
            velocity: Vec2::new(0.06, 0.05),
            nearest_wall_point: Point::new(0.2, -0.7),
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
        q.velocity = t.transform_vector(&p.velocity);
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
        assert_eq!(RENDEZVOUS_OBSERVATION_SIZE, 35);
        assert_eq!(PREDATOR_PREY_OBSERVATION_SIZE, 40);
        assert_eq!(NAVIGATION_OBSERVATION_SIZE, 44);
        let mut short = vec![0.0; 10];
        let err =
            encode_observation(Task::Navigation, &config(), &scene(), &mut short).unwrap_err();
        assert_eq!(err.expected, 44);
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
        let slots: Vec<&[f32]> = obs[5..COMMON_OBSERVATION_SIZE]
            .chunks(NEIGHBOUR_FIELDS)
            .collect();
        assert_eq!(slots.len(), K_NEIGHBOURS);
        // Five of the six neighbours are in range: five slots filled, the last all zero.
        assert!(slots[..5].iter().all(|s| s[0] == 1.0));
        assert!(slots[5].iter().all(|&x| x == 0.0));
        let slots = &slots[..5];
        let dists: Vec<f32> = slots
            .iter()
            .map(|s| (s[1] * s[1] + s[2] * s[2]).sqrt())
            .collect();
        assert!(dists.windows(2).all(|w| w[0] <= w[1]), "{dists:?}");
        assert!(dists.iter().all(|&d| d <= 1.0));
        // The nearest is the neighbour at (0.25, -0.05): 0.071 m away.
        assert!((dists[0] - 0.0707 / 0.8).abs() < 1e-3);

        // With only far neighbours, every slot is zero.
        let mut lonely = scene();
        lonely.neighbours.retain(|n| n.pose.position().x > 0.85);
        let obs = encode_observation_vec(Task::Rendezvous, &config(), &lonely);
        assert!(obs[5..].iter().all(|&x| x == 0.0));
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
    fn walls_beyond_the_sensing_radius_are_masked() {
        let base = scene();
        let mut far = base.clone();
        far.nearest_wall_point = Point::new(0.2, -1.0);
        let obs = encode_observation_vec(Task::Rendezvous, &config(), &far);
        assert_eq!(&obs[2..5], &[0.0, 0.0, 0.0]);
        let obs = encode_observation_vec(Task::Rendezvous, &config(), &base);
        assert_eq!(obs[2], 1.0);
    }

    #[test]
    fn decoding_gives_back_the_egocentric_scene() {
        let p = scene();
        let frame = p.pose;
        for task in Task::ALL {
            let obs = encode_observation_vec(task, &config(), &p);
            let view = decode_observation(task, &config(), &obs).unwrap();
            let close = |a: Vec2, b: Vec2| (a - b).norm() < 1e-5;
            assert!((view.forward_speed - p.twist.v).abs() < 1e-6);
            assert!((view.turn_rate - p.twist.w).abs() < 1e-5);
            let wall = frame.inverse_transform_point(&p.nearest_wall_point).coords;
            assert!(close(view.wall.unwrap(), wall));
            assert_eq!(view.neighbours.len(), 5, "the five in range");
            let nearest = &p.neighbours[2];
            let seen = view.neighbours[0];
            assert!(close(
                seen.position,
                frame
                    .inverse_transform_point(&nearest.pose.position())
                    .coords
            ));
            assert!(close(
                seen.velocity,
                frame.inverse_transform_vector(&(nearest.velocity - p.velocity))
            ));
            match task {
                Task::PredatorPrey => {
                    let prey = view.prey.unwrap();
                    let truth = p.prey.unwrap();
                    assert!(close(
                        prey.position,
                        frame.inverse_transform_point(&truth.position).coords
                    ));
                }
                Task::Navigation => {
                    let target = view.target.unwrap();
                    let truth = p.target.unwrap().centre;
                    assert!(close(
                        target.centre,
                        frame.inverse_transform_point(&truth).coords
                    ));
                    assert!(!target.inside);
                    assert_eq!(view.obstacles.len(), 2);
                }
                Task::Rendezvous => assert!(view.prey.is_none() && view.target.is_none()),
            }
        }
        let err = decode_observation(Task::Rendezvous, &config(), &[0.0; 3]).unwrap_err();
        assert_eq!(err.expected, RENDEZVOUS_OBSERVATION_SIZE);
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
            &robots,
            None,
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
