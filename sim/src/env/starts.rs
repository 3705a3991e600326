//! Where each task's episode starts: the team's layout (a chain for Rendezvous, a band for
//! Navigation, scattered for Predator-Prey), the prey and the target, drawn from the
//! episode's own stream.

use super::*;

impl Env {
    /// Draws the robots' starts, the prey and the target from `self.rng`.
    pub(super) fn draw_episode(&mut self) {
        let a = self.config.arena_half_extent_m;
        let starts = match self.config.task {
            Task::Rendezvous => self.chain_starts(),
            Task::Navigation => self.band_starts(),
            Task::PredatorPrey => {
                let lo = Point::new(-a, -a);
                let hi = Point::new(a, a);
                self.scattered_starts(lo, hi)
            }
        };
        for (robot, p) in self.world.robots.iter_mut().zip(&starts) {
            let heading = self.rng.random_range(-PI..PI);
            *robot = RobotBody {
                pose: pose(p.x, p.y, heading),
                twist: Twist::default(),
            };
        }
        self.prey = None;
        self.target = None;
        match self.config.task {
            Task::PredatorPrey => {
                let clearance = self.config.start_wall_clearance_m;
                let in_sight = self.prey_in_sight_share > 0.0
                    && self.rng.random::<f32>() < self.prey_in_sight_share;
                let (near, far) = if in_sight {
                    (0.25, 0.9 * self.config.sensing_radius_m)
                } else {
                    (self.config.prey_start_distance_m, f32::INFINITY)
                };
                let mut p = Point::origin();
                for _ in 0..1000 {
                    p = self.random_point(a - clearance);
                    let nearest = starts
                        .iter()
                        .map(|q| (*q - p).norm())
                        .fold(f32::INFINITY, f32::min);
                    if (near..=far).contains(&nearest) {
                        break;
                    }
                }
                let waypoint = self.random_point(a - clearance);
                self.prey = Some(Prey {
                    position: p,
                    velocity: Vec2::zeros(),
                    waypoint,
                });
            }
            Task::Navigation => {
                let x = self.rng.random_range(-0.6 * a..0.6 * a);
                self.target = Some(TargetPercept {
                    centre: Point::new(x, 0.63 * a),
                    radius: self.config.target_radius_m(),
                });
            }
            Task::Rendezvous => {}
        }
    }

    /// Whether a start point keeps the filter's clearances for any heading.
    pub(super) fn start_is_clear(&self, p: Point, placed: &[Point]) -> bool {
        let c = &self.config;
        let limit = c.arena_half_extent_m - c.start_wall_clearance_m;
        p.x.abs() <= limit
            && p.y.abs() <= limit
            && self
                .world
                .obstacles
                .iter()
                .all(|o| o.signed_distance(p) >= c.start_wall_clearance_m)
            && placed.iter().all(|q| (*q - p).norm() >= c.start_spacing_m)
    }

    /// Uniform starts in the box `lo..hi`, kept clear.
    pub(super) fn scattered_starts(&mut self, lo: Point, hi: Point) -> Vec<Point> {
        let mut placed = Vec::with_capacity(self.config.n_agents);
        for _ in 0..self.config.n_agents {
            let mut p = lo;
            for _ in 0..10_000 {
                p = Point::new(
                    self.rng.random_range(lo.x..hi.x),
                    self.rng.random_range(lo.y..hi.y),
                );
                if self.start_is_clear(p, &placed) {
                    break;
                }
            }
            placed.push(p);
        }
        placed
    }

    /// Rendezvous: a chain that wanders over the arena, each robot 0.75-0.95 R from the robot
    /// placed before it, so the sensing graph starts connected but sparse.
    pub(super) fn chain_starts(&mut self) -> Vec<Point> {
        let a = self.config.arena_half_extent_m;
        let clearance = self.config.start_wall_clearance_m;
        let r = self.config.sensing_radius_m;
        let n = self.config.n_agents;
        'restart: loop {
            let mut placed = vec![self.random_point(a - clearance)];
            let mut direction = self.rng.random_range(-PI..PI);
            while placed.len() < n {
                let last = *placed.last().expect("chain starts with one robot");
                let mut found = None;
                for _ in 0..200 {
                    let turn = self.rng.random_range(-0.6..0.6);
                    // A dense head, then a sparse tail: the team's centroid is no meeting
                    // point either.
                    let step = if 2 * placed.len() < n {
                        self.rng.random_range(0.4 * r..0.55 * r)
                    } else {
                        self.rng.random_range(0.8 * r..0.95 * r)
                    };
                    let p = last + unit_vector(direction + turn) * step;
                    if self.start_is_clear(p, &placed) {
                        direction += turn;
                        found = Some(p);
                        break;
                    }
                    // Boxed in (a wall ahead): try any direction.
                    direction = self.rng.random_range(-PI..PI);
                }
                match found {
                    Some(p) => placed.push(p),
                    None => continue 'restart,
                }
            }
            return placed;
        }
    }

    /// Navigation: clustered in a random stretch of the bottom band.
    pub(super) fn band_starts(&mut self) -> Vec<Point> {
        let a = self.config.arena_half_extent_m;
        let n = self.config.n_agents as f32;
        let width = (0.25 * a + 0.09 * a * n).min(1.8 * a);
        let x0 = self
            .rng
            .random_range(-0.9 * a..(0.9 * a - width).max(-0.9 * a + 1e-3));
        self.scattered_starts(Point::new(x0, -0.92 * a), Point::new(x0 + width, -0.55 * a))
    }

    pub(super) fn random_point(&mut self, half: f32) -> Point {
        Point::new(
            self.rng.random_range(-half..half),
            self.rng.random_range(-half..half),
        )
    }
}
