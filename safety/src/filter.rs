//! The barrier-certificate QP and its clarabel solvers.

use crate::output::{BrakeReason, ConstraintId, FilterStatus, SafetyOutput, Wall};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SecondOrderConeT, SolverStatus,
    SupportedConeT,
};
use hcswarm_core::{
    Calibration, DEFAULT_PROJECTION_DISTANCE_M, Obstacle, Point, Pose2, PoseExt, Vec2, is_finite,
};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::time::Instant;

/// Filter parameters. The defaults fit an E-puck2 at 10 Hz.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SafetyConfig {
    /// Robot body radius. By default 0.037 m.
    pub body_radius_m: f32,
    /// Distance of the projected point ahead of the axle. By default 0.03 m.
    pub projection_distance_m: f32,
    /// Gap kept between bodies, beyond contact. By default 0.02 m.
    pub margin_m: f32,
    /// Barrier gain `gamma` (1/s): how fast the robot may approach the safety boundary.
    /// Keep `gamma * control period` well below 1. By default 4 /s.
    pub barrier_gain: f32,
    /// Speed bound on the projected point. By default the E-puck2 top speed, 0.129 m/s.
    pub max_speed: f32,
    /// Share of a pairwise constraint a cooperative neighbour leaves to this robot. By default 1/2.
    pub cooperative_share: f32,
    /// At most this many constraints enter the QP, most urgent first. By default 32.
    pub max_constraints: usize,
    /// Interior-point iteration limit. By default 50.
    pub max_iterations: u32,
    /// Solver time limit in seconds. By default 2 ms.
    pub time_limit_s: f64,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        let c = Calibration::E_PUCK2;
        Self {
            body_radius_m: c.body_radius_m,
            projection_distance_m: DEFAULT_PROJECTION_DISTANCE_M,
            margin_m: 0.02,
            barrier_gain: 4.0,
            max_speed: c.top_speed(),
            cooperative_share: 0.5,
            max_constraints: 32,
            max_iterations: 50,
            time_limit_s: 0.002,
        }
    }
}

impl SafetyConfig {
    /// Smallest distance kept between two robots' projected points:
    /// two bodies, two projection distances and the margin.
    pub fn pair_safety_distance(&self) -> f32 {
        2.0 * (self.body_radius_m + self.projection_distance_m) + self.margin_m
    }

    /// Smallest distance kept between the projected point and an obstacle or wall.
    pub fn object_safety_distance(&self) -> f32 {
        self.body_radius_m + self.projection_distance_m + 0.5 * self.margin_m
    }
}

/// Another robot near this one.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct NeighbourState {
    /// Its pose (axle centre and heading).
    pub pose: Pose2,
    /// Its projected point's world velocity, when known (used for non-cooperative neighbours).
    pub velocity: Option<Vec2>,
    /// Whether it runs this filter too and so takes its share of each pairwise constraint.
    pub cooperative: bool,
}

impl NeighbourState {
    /// A neighbour that runs the same filter.
    pub fn cooperative(pose: Pose2) -> Self {
        Self {
            pose,
            velocity: None,
            cooperative: true,
        }
    }
}

/// An axis-aligned rectangular arena.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Arena {
    pub min: Point,
    pub max: Point,
}

impl Arena {
    /// A square arena of half-side `half_extent` centred on the origin.
    pub fn square(half_extent: f32) -> Self {
        Self {
            min: Point::new(-half_extent, -half_extent),
            max: Point::new(half_extent, half_extent),
        }
    }
}

/// One robot's situation for one control tick. Everything is in the world frame.
#[derive(Clone, Copy, Debug)]
pub struct SafetyInput<'a> {
    /// Own pose.
    pub pose: Pose2,
    /// Desired velocity of the projected point, m/s.
    pub nominal: Vec2,
    pub neighbours: &'a [NeighbourState],
    pub obstacles: &'a [Obstacle],
    pub arena: Option<Arena>,
}

/// A linear constraint `a . z >= -beta` on the normalised velocity `z = u / max_speed`,
/// with `a` of unit norm.
#[derive(Clone, Copy, Debug)]
struct Row {
    id: ConstraintId,
    a: [f64; 2],
    beta: f64,
}

/// A robot's safety filter. Keeps one clarabel solver per QP size and updates its data in
/// place each tick, so steady-state calls allocate only the small output.
pub struct SafetyFilter {
    config: SafetyConfig,
    rows: Vec<Row>,
    solvers: HashMap<usize, DefaultSolver<f64>>,
    a_values: Vec<f64>,
    b_values: Vec<f64>,
}

/// Slack under which a constraint counts as active.
const ACTIVE_TOLERANCE: f64 = 1e-5;
/// Violation of a normalised constraint accepted from the solver.
const FEASIBILITY_TOLERANCE: f64 = 1e-6;

impl SafetyFilter {
    pub fn new(config: SafetyConfig) -> Self {
        Self {
            config,
            rows: Vec::new(),
            solvers: HashMap::new(),
            a_values: Vec::new(),
            b_values: Vec::new(),
        }
    }

    pub fn config(&self) -> &SafetyConfig {
        &self.config
    }

    /// Projected point of a pose.
    pub fn projected_point(&self, pose: &Pose2) -> Point {
        pose.position() + pose.forward() * self.config.projection_distance_m
    }

    /// The safe velocity closest to `input.nominal`; see the crate docs for the guarantees.
    pub fn filter(&mut self, input: &SafetyInput<'_>) -> SafetyOutput {
        let started = Instant::now();
        let mut out = match self.build_rows(input) {
            Err(reason) => brake(reason),
            Ok(()) => self.solve(input),
        };
        out.intervened = out.velocity != input.nominal;
        out.solve_time = started.elapsed();
        out
    }

    /// Fills `self.rows` with the constraints that could bind; refuses unusable input.
    fn build_rows(&mut self, input: &SafetyInput<'_>) -> Result<(), BrakeReason> {
        let c = &self.config;
        self.rows.clear();
        if !input.pose.is_finite() || !is_finite(&input.nominal) {
            return Err(BrakeReason::InvalidInput);
        }
        let p = self.projected_point(&input.pose);
        let centre = input.pose.position();
        let gamma = c.barrier_gain as f64;
        let s = c.max_speed as f64;
        let push = |rows: &mut Vec<Row>, id, grad: Vec2, rhs: f64| {
            // grad . u >= -rhs  ->  (grad / |grad|) . z >= -rhs / (|grad| s)
            let g = ((grad.x as f64).powi(2) + (grad.y as f64).powi(2)).sqrt();
            let beta = rhs / (g * s);
            // Always satisfied inside the speed disc: leave it out.
            if beta < 1.0 {
                rows.push(Row {
                    id,
                    a: [grad.x as f64 / g, grad.y as f64 / g],
                    beta,
                });
            }
        };

        let ds = c.pair_safety_distance() as f64;
        for (j, n) in input.neighbours.iter().enumerate() {
            let id = ConstraintId::Neighbour(j);
            if !n.pose.is_finite() || n.velocity.is_some_and(|v| !is_finite(&v)) {
                return Err(BrakeReason::InvalidInput);
            }
            if (n.pose.position() - centre).norm() < 2.0 * c.body_radius_m {
                return Err(BrakeReason::Overlap(id));
            }
            let q = n.pose.position() + n.pose.forward() * c.projection_distance_m;
            let d = p - q;
            let dist2 = d.norm_squared() as f64;
            if dist2 < 1e-12 {
                return Err(BrakeReason::Overlap(id));
            }
            let h = dist2 - ds * ds;
            let mut rhs = if n.cooperative {
                c.cooperative_share as f64 * gamma * h
            } else {
                gamma * h
            };
            if !n.cooperative
                && let Some(v) = n.velocity
            {
                rhs -= 2.0 * d.dot(&v) as f64;
            }
            push(&mut self.rows, id, d * 2.0, rhs);
        }

        let dobj = c.object_safety_distance() as f64;
        for (k, o) in input.obstacles.iter().enumerate() {
            let id = ConstraintId::Obstacle(k);
            if !obstacle_finite(o) {
                return Err(BrakeReason::InvalidInput);
            }
            if o.signed_distance(centre) < c.body_radius_m - 1e-6 {
                return Err(BrakeReason::Overlap(id));
            }
            let (q, inflate) = match *o {
                Obstacle::Circle { centre, radius } => (centre, radius as f64),
                Obstacle::Box { .. } => (o.nearest_point(p), 0.0),
            };
            let d = p - q;
            let dist2 = d.norm_squared() as f64;
            if dist2 < 1e-12 || o.contains(p) {
                // The projected point is on or inside the box: no usable gradient.
                return Err(BrakeReason::Overlap(id));
            }
            let reach = inflate + dobj;
            let h = dist2 - reach * reach;
            push(&mut self.rows, id, d * 2.0, gamma * h);
        }

        if let Some(arena) = input.arena {
            if !(is_finite(&arena.min.coords) && is_finite(&arena.max.coords)) {
                return Err(BrakeReason::InvalidInput);
            }
            let r = c.body_radius_m;
            let walls = [
                (
                    Wall::East,
                    arena.max.x - centre.x,
                    arena.max.x - p.x,
                    Vec2::new(-1.0, 0.0),
                ),
                (
                    Wall::West,
                    centre.x - arena.min.x,
                    p.x - arena.min.x,
                    Vec2::new(1.0, 0.0),
                ),
                (
                    Wall::North,
                    arena.max.y - centre.y,
                    arena.max.y - p.y,
                    Vec2::new(0.0, -1.0),
                ),
                (
                    Wall::South,
                    centre.y - arena.min.y,
                    p.y - arena.min.y,
                    Vec2::new(0.0, 1.0),
                ),
            ];
            for (wall, body_gap, point_gap, inward) in walls {
                let id = ConstraintId::Wall(wall);
                if body_gap < r - 1e-4 {
                    return Err(BrakeReason::Overlap(id));
                }
                let h = point_gap as f64 - dobj;
                push(&mut self.rows, id, inward, gamma * h);
            }
        }

        // The most urgent constraints first, then cap the QP size.
        if self.rows.len() > c.max_constraints {
            self.rows.sort_by(|x, y| x.beta.total_cmp(&y.beta));
            self.rows.truncate(c.max_constraints);
        }
        Ok(())
    }

    fn solve(&mut self, input: &SafetyInput<'_>) -> SafetyOutput {
        let s = self.config.max_speed as f64;
        let z_nom = [input.nominal.x as f64 / s, input.nominal.y as f64 / s];
        let violated = |z: [f64; 2], tol: f64| {
            self.rows
                .iter()
                .any(|r| r.a[0] * z[0] + r.a[1] * z[1] < -r.beta - tol)
        };
        if z_nom[0].hypot(z_nom[1]) <= 1.0 && !violated(z_nom, 0.0) {
            return SafetyOutput {
                velocity: input.nominal,
                intervened: false,
                status: FilterStatus::Nominal,
                active: Vec::new(),
                constraints: self.rows.len(),
                iterations: 0,
                solve_time: Default::default(),
            };
        }

        let m = self.rows.len();
        // A: m linear rows, then the speed cone's 3 rows, column-major, dense.
        self.a_values.clear();
        for col in 0..2 {
            self.a_values.extend(self.rows.iter().map(|r| -r.a[col]));
            self.a_values.extend(if col == 0 {
                [0.0, -1.0, 0.0]
            } else {
                [0.0, 0.0, -1.0]
            });
        }
        self.b_values.clear();
        self.b_values.extend(self.rows.iter().map(|r| r.beta));
        self.b_values.extend([1.0, 0.0, 0.0]);
        let q = [-2.0 * z_nom[0], -2.0 * z_nom[1]];

        let solver = match self.solvers.entry(m) {
            std::collections::hash_map::Entry::Occupied(e) => {
                let solver = e.into_mut();
                let updated = solver
                    .update_q(&q.to_vec())
                    .and_then(|_| solver.update_A(&self.a_values))
                    .and_then(|_| solver.update_b(&self.b_values));
                if updated.is_err() {
                    return brake(BrakeReason::SolverFailed("data update refused".into()));
                }
                solver
            }
            std::collections::hash_map::Entry::Vacant(v) => {
                match new_solver(&self.config, m, &q, &self.a_values, &self.b_values) {
                    Some(solver) => v.insert(solver),
                    None => return brake(BrakeReason::SolverFailed("setup failed".into())),
                }
            }
        };
        solver.solve();
        let sol = &solver.solution;
        let iterations = sol.iterations;
        match sol.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {}
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                return brake(BrakeReason::Infeasible);
            }
            other => return brake(BrakeReason::SolverFailed(format!("{other:?}"))),
        }
        let z = [sol.x[0], sol.x[1]];
        if !(z[0].is_finite() && z[1].is_finite())
            || violated(z, FEASIBILITY_TOLERANCE)
            || z[0].hypot(z[1]) > 1.0 + FEASIBILITY_TOLERANCE
        {
            return brake(BrakeReason::BadSolution);
        }
        let mut active: Vec<ConstraintId> = self
            .rows
            .iter()
            .filter(|r| r.a[0] * z[0] + r.a[1] * z[1] + r.beta < ACTIVE_TOLERANCE)
            .map(|r| r.id)
            .collect();
        if z[0].hypot(z[1]) > 1.0 - ACTIVE_TOLERANCE {
            active.push(ConstraintId::Speed);
        }
        // Clip the last 1e-6 of a tolerance so callers see the bound exactly.
        let velocity =
            Vec2::new((z[0] * s) as f32, (z[1] * s) as f32).cap_magnitude(self.config.max_speed);
        SafetyOutput {
            velocity,
            intervened: true,
            status: FilterStatus::Solved,
            active,
            constraints: m,
            iterations,
            solve_time: Default::default(),
        }
    }
}

fn new_solver(
    config: &SafetyConfig,
    m: usize,
    q: &[f64; 2],
    a_values: &[f64],
    b: &[f64],
) -> Option<DefaultSolver<f64>> {
    let rows = m + 3;
    let p = CscMatrix::new(2, 2, vec![0, 1, 2], vec![0, 1], vec![2.0, 2.0]);
    let rowval: Vec<usize> = (0..2).flat_map(|_| 0..rows).collect();
    let a = CscMatrix::new(rows, 2, vec![0, rows, 2 * rows], rowval, a_values.to_vec());
    let mut cones: Vec<SupportedConeT<f64>> = Vec::with_capacity(2);
    if m > 0 {
        cones.push(NonnegativeConeT(m));
    }
    cones.push(SecondOrderConeT(3));
    let settings = DefaultSettings {
        verbose: false,
        max_iter: config.max_iterations,
        time_limit: config.time_limit_s,
        // Keep the problem's structure fixed so later ticks can update the data in place;
        // rows are already normalised, so equilibration buys nothing.
        presolve_enable: false,
        input_sparse_dropzeros: false,
        equilibrate_enable: false,
        ..DefaultSettings::default()
    };
    DefaultSolver::new(&p, q, &a, b, &cones, settings).ok()
}

fn brake(reason: BrakeReason) -> SafetyOutput {
    SafetyOutput {
        velocity: Vec2::zeros(),
        intervened: true,
        status: FilterStatus::Braking(reason),
        active: Vec::new(),
        constraints: 0,
        iterations: 0,
        solve_time: Default::default(),
    }
}

fn obstacle_finite(o: &Obstacle) -> bool {
    match *o {
        Obstacle::Circle { centre, radius } => is_finite(&centre.coords) && radius.is_finite(),
        Obstacle::Box {
            centre,
            half_extents,
        } => is_finite(&centre.coords) && is_finite(&half_extents),
    }
}
