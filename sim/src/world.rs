//! The physical world of one environment: arena, static obstacles and differential-drive
//! robots, integrated with sub-steps, with collisions detected, counted and resolved.

use crate::grid::{GRID_MIN_ROBOTS, Grid};
use hcswarm_core::{
    Calibration, Obstacle, Point, Pose2, PoseExt, Twist, UnitComplex, Vec2, WheelSpeeds,
};
use hcswarm_task::nearest_wall_point;
use serde::{Deserialize, Serialize};

/// Smallest cell of the contact grid of a large team.
const CONTACT_CELL_M: f32 = 0.15;

/// One simulated robot.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RobotBody {
    pub pose: Pose2,
    /// The twist the robot moved with during the last control step.
    pub twist: Twist,
}

impl RobotBody {
    /// World-frame velocity of the axle centre.
    pub fn velocity(&self) -> Vec2 {
        self.pose.forward() * self.twist.v
    }

    /// Position of the axle centre.
    pub fn position(&self) -> Point {
        self.pose.position()
    }
}

/// Contacts counted during one control step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Contacts {
    /// Pairs of robots that touched at any sub-step.
    pub robot_robot: u32,
    /// (robot, obstacle) pairs that touched at any sub-step.
    pub robot_obstacle: u32,
    /// Robots that touched an arena wall (not a collision: walls only stop robots).
    pub robot_wall: u32,
}

/// Arena, obstacles and robots of one environment.
#[derive(Clone, Debug, PartialEq)]
pub struct World {
    /// Half the side of the square arena centred on the origin.
    pub half_extent: f32,
    pub obstacles: Vec<Obstacle>,
    pub robots: Vec<RobotBody>,
    pub calibration: Calibration,
    // Contact flags of the current control step, one bit per pair, reused between steps.
    pair_flags: Vec<u64>,
    obstacle_flags: Vec<u64>,
    wall_flags: Vec<u64>,
    // Large teams: the robots' cells at each sub-step and the candidates of one robot.
    grid: Grid,
    candidates: Vec<usize>,
    // Per robot: midpoint heading of the next sub-step, the turn per sub-step, half of it.
    directions: Vec<(UnitComplex<f32>, UnitComplex<f32>, UnitComplex<f32>)>,
}

fn set_bit(flags: &mut [u64], i: usize) {
    flags[i / 64] |= 1 << (i % 64);
}

fn count_bits(flags: &[u64]) -> u32 {
    flags.iter().map(|f| f.count_ones()).sum()
}

impl World {
    /// An empty arena of the given half-extent.
    pub fn new(half_extent: f32, calibration: Calibration) -> Self {
        Self {
            half_extent,
            obstacles: Vec::new(),
            robots: Vec::new(),
            calibration,
            pair_flags: Vec::new(),
            obstacle_flags: Vec::new(),
            wall_flags: Vec::new(),
            grid: Grid::default(),
            candidates: Vec::new(),
            directions: Vec::new(),
        }
    }

    /// The arena boundary point closest to `p`.
    pub fn nearest_wall_point(&self, p: Point) -> Point {
        nearest_wall_point(self.half_extent, p)
    }

    /// Advances the world by `dt` seconds in `substeps` steps with the given wheel speeds
    /// (one per robot, steps/s, saturated by the caller) and returns the contacts seen.
    pub fn step(&mut self, wheels: &[WheelSpeeds], dt: f32, substeps: u32) -> Contacts {
        assert_eq!(
            wheels.len(),
            self.robots.len(),
            "one wheel command per robot"
        );
        let n = self.robots.len();
        let pairs = n * n.saturating_sub(1) / 2;
        self.pair_flags.clear();
        self.pair_flags.resize(pairs.div_ceil(64), 0);
        self.obstacle_flags.clear();
        self.obstacle_flags
            .resize((n * self.obstacles.len()).div_ceil(64), 0);
        self.wall_flags.clear();
        self.wall_flags.resize(n.div_ceil(64), 0);

        for (robot, &w) in self.robots.iter_mut().zip(wheels) {
            robot.twist = self.calibration.wheels_to_twist(w);
        }
        let h = dt / substeps as f32;
        // Midpoint rule, exact for straight lines and second order on arcs. The twist is
        // constant over the control period, so the midpoint heading of each sub-step is the
        // previous one turned by `w h`: two sin_cos per robot instead of one per sub-step.
        self.directions.clear();
        self.directions.extend(self.robots.iter().map(|r| {
            let turn = UnitComplex::new(r.twist.w * h);
            let half = UnitComplex::new(0.5 * r.twist.w * h);
            (r.pose.rotation * half, turn, half)
        }));
        for _ in 0..substeps {
            for (robot, (dir, turn, _)) in self.robots.iter_mut().zip(self.directions.iter_mut()) {
                let v = robot.twist.v;
                robot.pose.translation.vector += Vec2::new(dir.re, dir.im) * (v * h);
                *dir = *turn * *dir;
            }
            self.resolve_contacts();
        }
        // Past the last sub-step's midpoint by half a turn: back by half a turn is the end.
        for (robot, (dir, _, half)) in self.robots.iter_mut().zip(&self.directions) {
            robot.pose.rotation = *dir / *half;
            robot.pose.rotation.renormalize_fast();
        }
        Contacts {
            robot_robot: count_bits(&self.pair_flags),
            robot_obstacle: count_bits(&self.obstacle_flags),
            robot_wall: count_bits(&self.wall_flags),
        }
    }

    /// Separates two robots `i < j` that overlap, flagging their pair `pair`.
    fn separate(&mut self, i: usize, j: usize, pair: usize) {
        let min_d = 2.0 * self.calibration.body_radius_m;
        let d = self.robots[j].pose.translation.vector - self.robots[i].pose.translation.vector;
        let d2 = d.norm_squared();
        if d2 < min_d * min_d {
            set_bit(&mut self.pair_flags, pair);
            let dist = d2.sqrt();
            let normal = if dist > 1e-9 {
                d * (1.0 / dist)
            } else {
                Vec2::new(1.0, 0.0)
            };
            let push = normal * (0.5 * (min_d - dist));
            self.robots[i].pose.translation.vector -= push;
            self.robots[j].pose.translation.vector += push;
        }
    }

    /// Separates overlapping bodies and flags the contacts. Pairs are resolved in the order
    /// `(i, j)`, `i < j`; a large team checks only the pairs whose grid cells touch at the
    /// sub-step's start (every pair in contact then), small teams every pair.
    fn resolve_contacts(&mut self) {
        self.resolve_contacts_by(self.robots.len() > GRID_MIN_ROBOTS);
    }

    fn resolve_contacts_by(&mut self, grid: bool) {
        let r = self.calibration.body_radius_m;
        let n = self.robots.len();
        if grid {
            // Cells of at least a contact distance, and not so small that a dense team
            // spreads over hundreds of thousands of them.
            let cell = (2.0 * r).max(CONTACT_CELL_M);
            self.grid.build(
                self.robots.iter().map(|b| b.position()),
                self.half_extent,
                cell,
            );
            let mut candidates = std::mem::take(&mut self.candidates);
            for i in 0..n {
                candidates.clear();
                self.grid
                    .candidates(self.robots[i].position(), &mut candidates);
                candidates.retain(|&j| j > i);
                candidates.sort_unstable();
                // Index of pair (i, j) in the all-pairs order.
                let first = i * (2 * n - i - 1) / 2;
                for &j in &candidates {
                    self.separate(i, j, first + j - i - 1);
                }
            }
            self.candidates = candidates;
        } else {
            let mut pair = 0;
            for i in 0..n {
                for j in i + 1..n {
                    self.separate(i, j, pair);
                    pair += 1;
                }
            }
        }
        let n_obstacles = self.obstacles.len();
        for (i, robot) in self.robots.iter_mut().enumerate() {
            let mut p = robot.pose.position();
            for (k, o) in self.obstacles.iter().enumerate() {
                if o.clear_of(p, r) {
                    continue;
                }
                let q = o.nearest_point(p);
                let inside = o.contains(p);
                let d = p - q;
                let dist = d.norm();
                if inside || dist < r {
                    set_bit(&mut self.obstacle_flags, i * n_obstacles + k);
                    let normal = if dist < 1e-9 {
                        Vec2::new(1.0, 0.0)
                    } else if inside {
                        -d * (1.0 / dist)
                    } else {
                        d * (1.0 / dist)
                    };
                    p = q + normal * r;
                }
            }
            let limit = self.half_extent - r;
            if p.x.abs() > limit || p.y.abs() > limit {
                set_bit(&mut self.wall_flags, i);
                p.x = p.x.clamp(-limit, limit);
                p.y = p.y.clamp(-limit, limit);
            }
            robot.pose.translation.vector = p.coords;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hcswarm_core::pose;

    fn world_with(poses: &[Pose2]) -> World {
        let mut w = World::new(1.0, Calibration::E_PUCK2);
        w.robots = poses
            .iter()
            .map(|&pose| RobotBody {
                pose,
                twist: Twist::default(),
            })
            .collect();
        w
    }

    #[test]
    fn straight_drive_covers_v_times_t() {
        let mut w = world_with(&[pose(0.0, 0.0, 0.0)]);
        let wheels = [WheelSpeeds {
            left: 500.0,
            right: 500.0,
        }];
        for _ in 0..10 {
            w.step(&wheels, 0.1, 4);
        }
        let expected = 0.5 * Calibration::E_PUCK2.top_speed() * 1.0;
        assert!((w.robots[0].position().x - expected).abs() < 1e-4);
        assert!(w.robots[0].position().y.abs() < 1e-6);
    }

    #[test]
    fn arc_stays_on_its_circle() {
        let c = Calibration::E_PUCK2;
        let wheels = [WheelSpeeds {
            left: 300.0,
            right: 700.0,
        }];
        let t = c.wheels_to_twist(wheels[0]);
        let radius = t.v / t.w;
        let mut w = world_with(&[pose(0.0, -radius, 0.0)]);
        // Centre of the arc is the origin; integrate 3 s.
        for _ in 0..30 {
            w.step(&wheels, 0.1, 4);
        }
        let p = w.robots[0].position();
        assert!(
            (p.coords.norm() - radius).abs() < 1e-3,
            "{} vs {radius}",
            p.coords.norm()
        );
        let expected = UnitComplex::new(t.w * 3.0);
        assert!(w.robots[0].pose.rotation.angle_to(&expected).abs() < 1e-3);
    }

    #[test]
    fn head_on_robots_collide_once_per_step_and_separate() {
        let mut w = world_with(&[
            pose(-0.045, 0.0, 0.0),
            pose(0.045, 0.0, std::f32::consts::PI),
        ]);
        let wheels = [WheelSpeeds {
            left: 1000.0,
            right: 1000.0,
        }; 2];
        let c = w.step(&wheels, 0.1, 4);
        assert_eq!(c.robot_robot, 1);
        let d = (w.robots[0].position() - w.robots[1].position()).norm();
        assert!(d >= 2.0 * 0.037 - 1e-5, "overlap left: {d}");
        // Far apart: no contact.
        let mut far = world_with(&[pose(-0.5, 0.0, 0.0), pose(0.5, 0.0, 0.0)]);
        assert_eq!(far.step(&wheels, 0.1, 4).robot_robot, 0);
    }

    #[test]
    fn obstacles_and_walls_stop_robots() {
        let mut w = world_with(&[pose(-0.3, 0.0, 0.0), pose(0.9, 0.5, 0.0)]);
        w.obstacles.push(Obstacle::Circle {
            centre: Point::new(0.0, 0.0),
            radius: 0.2,
        });
        let wheels = [WheelSpeeds {
            left: 1000.0,
            right: 1000.0,
        }; 2];
        let mut hits = 0;
        let mut walls = 0;
        for _ in 0..20 {
            let c = w.step(&wheels, 0.1, 4);
            hits += c.robot_obstacle;
            walls += c.robot_wall;
        }
        assert!(hits > 0 && walls > 0);
        let p = w.robots[0].position();
        assert!(
            p.coords.norm() >= 0.2 + 0.037 - 1e-4,
            "robot inside obstacle: {p:?}"
        );
        assert!(w.robots[1].position().x <= 1.0 - 0.037 + 1e-6);
    }

    #[test]
    fn the_grid_resolves_a_crowd_as_every_pair_does() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        // 200 robots in a 2 m x 2 m corner of a 30 m arena: many contacts, some chains.
        let poses: Vec<Pose2> = (0..200)
            .map(|_| {
                hcswarm_core::pose(
                    rng.random_range(-14.0..-12.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-3.0..3.0),
                )
            })
            .collect();
        let mut grid = world_with(&poses);
        grid.half_extent = 15.0;
        let mut pairs = grid.clone();
        for world in [&mut grid, &mut pairs] {
            let n = world.robots.len();
            world.pair_flags = vec![0; (n * (n - 1) / 2).div_ceil(64)];
            world.obstacle_flags = Vec::new();
            world.wall_flags = vec![0; n.div_ceil(64)];
        }
        grid.resolve_contacts_by(true);
        pairs.resolve_contacts_by(false);
        assert!(count_bits(&pairs.pair_flags) > 50, "a crowd has contacts");
        assert_eq!(
            grid.pair_flags, pairs.pair_flags,
            "the same pairs in contact"
        );
        assert_eq!(
            grid.robots, pairs.robots,
            "the same separations, bit for bit"
        );
    }

    #[test]
    fn nearest_wall_point_picks_the_closest_side() {
        let w = World::new(1.0, Calibration::E_PUCK2);
        assert_eq!(
            w.nearest_wall_point(Point::new(0.9, 0.2)),
            Point::new(1.0, 0.2)
        );
        assert_eq!(
            w.nearest_wall_point(Point::new(0.1, -0.7)),
            Point::new(0.1, -1.0)
        );
    }
}
