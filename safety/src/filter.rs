//! The barrier-certificate QP and its clarabel solvers.

use crate::output::{BrakeReason, ConstraintId, FilterStatus, SafetyOutput, Wall};
use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SecondOrderConeT, SolverStatus,
    SupportedConeT,
};
use hcswarm_core::{
    Calibration, DEFAULT_PROJECTION_DISTANCE_M, Obstacle, Point, Pose2, PoseExt, UnitComplex, Vec2,
    is_finite,
};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::time::Instant;

/// Filter parameters. The defaults fit an E-puck2 at 10 Hz.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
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
    /// Inside the safety distance, the filter demands escape along each violated barrier's
    /// normal at `barrier_gain * |h|`, but never faster than this fraction of `max_speed`,
    /// so the demand stays one the robot can deliver. By default 0.5.
    pub max_escape_fraction: f32,
    /// Share of a pairwise constraint a cooperative neighbour leaves to this robot. By default 1/2.
    pub cooperative_share: f32,
    /// At most this many constraints enter the QP, most urgent first. By default 32.
    pub max_constraints: usize,
    /// Interior-point iteration limit: the only bound on the solver, so the same scene gives
    /// the same answer however busy the machine is. By default 50.
    pub max_iterations: u32,
    /// Deadlock breaking: when a neighbour or an obstacle cuts the progress along the nominal
    /// direction below this fraction of the nominal speed, the filter also tries the nominal
    /// turned right by [`SafetyConfig::sidestep_angle_rad`] and keeps whichever answer moves
    /// the robot more. 0 turns it off. By default 0.5.
    pub stall_fraction: f32,
    /// How far right the sidestep turns the nominal. By default 90 degrees.
    pub sidestep_angle_rad: f32,
    /// Nominal commands slower than this fraction of `max_speed` never sidestep (a robot
    /// settling at its goal is not stalled). By default 0.5.
    pub sidestep_min_speed_fraction: f32,
    /// Hysteresis of the deadlock rule: after this many consecutive sidestepping ticks held
    /// back by a neighbour (a sidestep no robot holds back, along an obstacle, starts the
    /// count afresh: it rounds the obstacle) whose mean progress along the nominal stayed below
    /// [`SafetyConfig::sidestep_min_progress_fraction`] of the top speed, the robot stops
    /// sidestepping and settles (a goal it cannot reach, as when a whole team is sent to
    /// one point, would have it orbit for ever), until its nominal direction turns by more
    /// than 45 degrees or no robot blocks it. 0 turns the hysteresis off. By default 50
    /// (5 s at 10 Hz).
    pub sidestep_patience_ticks: u32,
    /// See [`SafetyConfig::sidestep_patience_ticks`]. By default 0.05.
    pub sidestep_min_progress_fraction: f32,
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
            max_escape_fraction: 0.5,
            cooperative_share: 0.5,
            max_constraints: 32,
            max_iterations: 50,
            stall_fraction: 0.5,
            sidestep_angle_rad: std::f32::consts::FRAC_PI_2,
            sidestep_min_speed_fraction: 0.5,
            sidestep_patience_ticks: 50,
            sidestep_min_progress_fraction: 0.05,
        }
    }
}

impl SafetyConfig {
    /// Smallest distance kept between two robots' projected points:
    /// two bodies, two projection distances and the margin.
    pub fn pair_safety_distance(&self) -> f32 {
        2.0 * (self.body_radius_m + self.projection_distance_m) + self.margin_m
    }

    /// Smallest distance kept between two robots' axle centres while their projected points
    /// are inside the pair safety distance: two bodies and half the margin.
    pub fn body_safety_distance(&self) -> f32 {
        2.0 * self.body_radius_m + 0.5 * self.margin_m
    }

    /// Smallest distance kept between the projected point and an obstacle or wall.
    pub fn object_safety_distance(&self) -> f32 {
        self.body_radius_m + self.projection_distance_m + 0.5 * self.margin_m
    }

    /// Checks that the numbers make a filter; the error names the field and its rule.
    pub fn validate(&self) -> Result<(), InvalidSafetyConfig> {
        let invalid = |field: &'static str, rule: &'static str, value: f32| {
            Err(InvalidSafetyConfig {
                field,
                rule,
                value: value.to_string(),
            })
        };
        let positive = [
            ("body_radius_m", self.body_radius_m),
            ("projection_distance_m", self.projection_distance_m),
            ("barrier_gain", self.barrier_gain),
            ("max_speed", self.max_speed),
            ("max_escape_fraction", self.max_escape_fraction),
            ("cooperative_share", self.cooperative_share),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return invalid(name, "a positive number", v);
            }
        }
        let fractions = [
            ("max_escape_fraction", self.max_escape_fraction),
            ("cooperative_share", self.cooperative_share),
            ("stall_fraction", self.stall_fraction),
            (
                "sidestep_min_speed_fraction",
                self.sidestep_min_speed_fraction,
            ),
            (
                "sidestep_min_progress_fraction",
                self.sidestep_min_progress_fraction,
            ),
        ];
        for (name, v) in fractions {
            if !(0.0..=1.0).contains(&v) {
                return invalid(name, "within [0, 1]", v);
            }
        }
        if !(self.margin_m.is_finite() && self.margin_m >= 0.0) {
            return invalid("margin_m", ">= 0", self.margin_m);
        }
        if !self.sidestep_angle_rad.is_finite() {
            return invalid("sidestep_angle_rad", "finite", self.sidestep_angle_rad);
        }
        if self.max_constraints == 0 {
            return invalid("max_constraints", "at least 1", 0.0);
        }
        if self.max_iterations == 0 {
            return invalid("max_iterations", "at least 1", 0.0);
        }
        Ok(())
    }
}

/// A safety configuration that makes no filter: the field, the rule it breaks, its value.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("invalid safety configuration: {field} must be {rule}, got {value}")]
pub struct InvalidSafetyConfig {
    pub field: &'static str,
    pub rule: &'static str,
    pub value: String,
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
    /// How much farther than the pair safety distance to keep from it: how far the two may
    /// have closed in since their poses were measured (the poses' ages at the top speed,
    /// or a lost track's growing uncertainty). By default 0.
    #[serde(default)]
    pub extra_distance_m: f32,
}

impl NeighbourState {
    /// A neighbour that runs the same filter.
    pub fn cooperative(pose: Pose2) -> Self {
        Self {
            pose,
            velocity: None,
            cooperative: true,
            extra_distance_m: 0.0,
        }
    }

    /// A body that does not run this filter (a person, another team's robot, a robot whose
    /// track is lost): this robot keeps the whole constraint, subtracting its velocity when
    /// known.
    pub fn non_cooperative(pose: Pose2, velocity: Option<Vec2>) -> Self {
        Self {
            pose,
            velocity,
            cooperative: false,
            extra_distance_m: 0.0,
        }
    }

    /// The same neighbour kept `extra_m` farther away.
    pub fn with_extra_distance(self, extra_m: f32) -> Self {
        Self {
            extra_distance_m: extra_m,
            ..self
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
    /// How far this robot may have moved since its own pose was measured (its age at the top
    /// speed): added to every obstacle and wall distance. Neighbours carry the pair's in
    /// [`NeighbourState::extra_distance_m`]. 0 for a pose measured this instant.
    pub pose_age_margin_m: f32,
}

/// One constraint on the normalised velocity `z = u / max_speed`, with `a` of unit norm:
/// `a . z >= -beta` while the barrier holds (`beta >= 0`), `a . z >= t * escape` once it
/// is violated (`beta = 0`, `escape > 0`, `t` the QP's escape variable).
#[derive(Clone, Copy, Debug)]
struct Row {
    id: ConstraintId,
    a: [f64; 2],
    beta: f64,
    escape: f64,
}

impl Row {
    /// Slack of the row at `z` for escape level `t` (negative: violated).
    fn slack(&self, z: [f64; 2], t: f64) -> f64 {
        self.a[0] * z[0] + self.a[1] * z[1] + self.beta - t * self.escape
    }
}

/// A robot's safety filter. Keeps one clarabel solver per QP size and updates its data in
/// place each tick, so steady-state calls allocate only the small output.
pub struct SafetyFilter {
    config: SafetyConfig,
    sidesteps: SidestepMemory,
    rows: Vec<Row>,
    solvers: HashMap<usize, DefaultSolver<f64>>,
    a_values: Vec<f64>,
    b_values: Vec<f64>,
}

/// Slack under which a constraint counts as active.
const ACTIVE_TOLERANCE: f64 = 1e-5;
/// Violation of a normalised constraint accepted from the solver.
const FEASIBILITY_TOLERANCE: f64 = 1e-6;
/// Weight of `(1 - t)^2` in the objective: large enough that the QP escapes whenever any
/// admissible velocity does (the objective's other term changes by at most 10 across the
/// disc), small enough to keep the problem well conditioned.
const ESCAPE_WEIGHT: f64 = 1e4;
/// Escape levels below this are solver noise: no motion increases the violated barriers.
const MIN_ESCAPE_LEVEL: f64 = 1e-7;

/// cos 45 degrees: a settled robot's nominal turning farther than that is a new command.
const FRAC_1_SQRT_2: f64 = std::f64::consts::FRAC_1_SQRT_2;

/// The deadlock rule's recent history, for its hysteresis.
#[derive(Clone, Copy, Debug, Default)]
struct SidestepMemory {
    /// Consecutive sidestepping ticks in the current window, and their summed progress along
    /// the nominal direction (normalised by the top speed).
    ticks: u32,
    progress: f64,
    /// Set once a window made too little progress: the nominal direction it settled on.
    settled_along: Option<[f64; 2]>,
}

/// The QP's answer before it becomes a [`SafetyOutput`].
struct Solution {
    z: [f64; 2],
    escape_level: f64,
    iterations: u32,
}

impl SafetyFilter {
    pub fn new(config: SafetyConfig) -> Self {
        Self {
            config,
            sidesteps: SidestepMemory::default(),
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
        if matches!(
            out.status,
            FilterStatus::Braking(BrakeReason::SolverFailed(_) | BrakeReason::BadSolution)
        ) {
            // A degenerate QP (a crowd packed inside each other's safety distances, rows
            // nearly parallel): the same scene shifted by a tenth of a millimetre, far below
            // the margin, is solved instead. Failing that, the robot holds.
            out = hold();
            for (dx, dy) in SHIFTS {
                let mut shifted = *input;
                shifted.pose.translation.vector += Vec2::new(dx, dy) * crate::DEGENERATE_SHIFT_M;
                if self.build_rows(&shifted).is_ok() {
                    let retry = self.solve(&shifted);
                    if retry.status == FilterStatus::Solved {
                        out = retry;
                        break;
                    }
                }
            }
        }
        out.solve_time = started.elapsed();
        out
    }

    /// Fills `self.rows` with the constraints that could bind; refuses unusable input.
    fn build_rows(&mut self, input: &SafetyInput<'_>) -> Result<(), BrakeReason> {
        self.rows.clear();
        if !input.pose.is_valid()
            || !is_finite(&input.nominal)
            || !usable_extra(input.pose_age_margin_m)
        {
            return Err(BrakeReason::InvalidInput);
        }
        let p = self.projected_point(&input.pose);
        let c = &self.config;
        let mut rows = Rows {
            rows: &mut self.rows,
            max_speed: c.max_speed as f64,
            max_escape: c.max_escape_fraction as f64,
        };
        neighbour_rows(c, input, p, &mut rows)?;
        let dobj = (c.object_safety_distance() + input.pose_age_margin_m) as f64;
        obstacle_rows(c, input.obstacles, p, dobj, &mut rows)?;
        if let Some(arena) = input.arena {
            wall_rows(c, &arena, p, dobj, &mut rows)?;
        }
        // The most urgent constraints first (violated ones by demanded escape), then cap
        // the QP size.
        if self.rows.len() > c.max_constraints {
            self.rows
                .sort_by(|x, y| (x.beta - x.escape).total_cmp(&(y.beta - y.escape)));
            self.rows.truncate(c.max_constraints);
        }
        Ok(())
    }

    fn solve(&mut self, input: &SafetyInput<'_>) -> SafetyOutput {
        let c = self.config.clone();
        let s = c.max_speed as f64;
        // A nominal command beyond the top speed is only scaled down, which is not an
        // intervention.
        let nominal = input.nominal.cap_magnitude(c.max_speed);
        let z_nom = [nominal.x as f64 / s, nominal.y as f64 / s];
        let violated = self.rows.iter().filter(|r| r.escape > 0.0).count();
        if violated == 0 && self.rows.iter().all(|r| r.slack(z_nom, 0.0) >= 0.0) {
            self.sidesteps = SidestepMemory::default();
            return SafetyOutput {
                velocity: nominal,
                intervened: false,
                status: FilterStatus::Nominal,
                active: Vec::new(),
                constraints: self.rows.len(),
                violated: 0,
                escape_level: 1.0,
                sidestep: false,
                settled: false,
                iterations: 0,
                solve_time: Default::default(),
            };
        }

        let mut best = match self.solve_qp(z_nom) {
            Ok(sol) => sol,
            Err(reason) => return brake(reason),
        };
        let mut sidestep = false;
        let nominal_norm = (z_nom[0] * z_nom[0] + z_nom[1] * z_nom[1]).sqrt();
        let progress = (best.z[0] * z_nom[0] + best.z[1] * z_nom[1]) / nominal_norm.max(1e-12);
        // Whether a row of the kind `of` binds at `sol`.
        let held_by = |rows: &[Row], sol: &Solution, of: fn(&ConstraintId) -> bool| {
            rows.iter()
                .any(|r| of(&r.id) && r.slack(sol.z, sol.escape_level) < 1e-3)
        };
        let not_a_wall: fn(&ConstraintId) -> bool = |id| !matches!(id, ConstraintId::Wall(_));
        let a_robot: fn(&ConstraintId) -> bool =
            |id| matches!(id, ConstraintId::Neighbour(_) | ConstraintId::Body(_));
        let blocked_by_others = held_by(&self.rows, &best, not_a_wall);
        let blocked_by_robots = held_by(&self.rows, &best, a_robot);
        let stalled = c.stall_fraction > 0.0
            && nominal_norm >= c.sidestep_min_speed_fraction as f64
            && progress < c.stall_fraction as f64 * nominal_norm
            && blocked_by_others;
        let direction = [
            z_nom[0] / nominal_norm.max(1e-12),
            z_nom[1] / nominal_norm.max(1e-12),
        ];
        if !stalled {
            self.sidesteps = SidestepMemory::default();
        } else if let Some(settled) = self.sidesteps.settled_along {
            // Settled: stay so while the nominal keeps its direction and the crowd is there.
            if settled[0] * direction[0] + settled[1] * direction[1] < FRAC_1_SQRT_2
                || !blocked_by_robots
            {
                self.sidesteps = SidestepMemory::default();
            }
        }
        if stalled && self.sidesteps.settled_along.is_none() {
            // Symmetric scenes stall: every robot turning the same way breaks the tie.
            let turned = UnitComplex::new(-c.sidestep_angle_rad) * nominal;
            let z_turned = [turned.x as f64 / s, turned.y as f64 / s];
            if let Ok(alt) = self.solve_qp(z_turned) {
                let speed = |z: [f64; 2]| z[0].hypot(z[1]);
                if speed(alt.z) > speed(best.z) + 1e-6
                    && alt.escape_level >= best.escape_level - 1e-6
                {
                    best = alt;
                    sidestep = true;
                }
            }
            // Only a crowd makes a goal unreachable for good: a sidestep that no robot holds
            // back slides along an obstacle (or out of a row of robots stuck under one),
            // turning the same way tick after tick, and rounds it however long it is.
            if sidestep && !held_by(&self.rows, &best, a_robot) {
                self.sidesteps = SidestepMemory::default();
            } else if sidestep && c.sidestep_patience_ticks > 0 {
                let m = &mut self.sidesteps;
                m.ticks += 1;
                m.progress += best.z[0] * direction[0] + best.z[1] * direction[1];
                if m.ticks >= c.sidestep_patience_ticks {
                    if m.progress / (m.ticks as f64) < c.sidestep_min_progress_fraction as f64 {
                        m.settled_along = Some(direction);
                    }
                    m.ticks = 0;
                    m.progress = 0.0;
                }
            }
        }

        let z = best.z;
        let active: Vec<ConstraintId> = self
            .rows
            .iter()
            .filter(|r| r.slack(z, best.escape_level) < ACTIVE_TOLERANCE)
            .map(|r| r.id)
            .chain((z[0].hypot(z[1]) > 1.0 - ACTIVE_TOLERANCE).then_some(ConstraintId::Speed))
            .collect();
        // Clip the last 1e-6 of a tolerance so callers see the bound exactly.
        let velocity =
            Vec2::new((z[0] * s) as f32, (z[1] * s) as f32).cap_magnitude(self.config.max_speed);
        SafetyOutput {
            intervened: velocity != nominal,
            velocity,
            status: FilterStatus::Solved,
            active,
            constraints: self.rows.len(),
            violated,
            escape_level: if violated > 0 {
                best.escape_level as f32
            } else {
                1.0
            },
            sidestep,
            settled: self.sidesteps.settled_along.is_some(),
            iterations: best.iterations,
            solve_time: Default::default(),
        }
    }

    /// Solves `min |z - z_nom|^2 + W (1 - t)^2` over `z` in the unit disc and `t` in
    /// [0, 1] subject to every row. Always feasible (`z = 0, t = 0`).
    fn solve_qp(&mut self, z_nom: [f64; 2]) -> Result<Solution, BrakeReason> {
        let m = self.rows.len();
        // A, column-major and dense: m rows, then t >= 0, t <= 1, then the speed cone's 3 rows.
        self.a_values.clear();
        for col in 0..2 {
            self.a_values.extend(self.rows.iter().map(|r| -r.a[col]));
            self.a_values.extend([0.0, 0.0, 0.0]);
            self.a_values
                .extend(if col == 0 { [-1.0, 0.0] } else { [0.0, -1.0] });
        }
        self.a_values.extend(self.rows.iter().map(|r| r.escape));
        self.a_values.extend([-1.0, 1.0, 0.0, 0.0, 0.0]);
        self.b_values.clear();
        self.b_values.extend(self.rows.iter().map(|r| r.beta));
        self.b_values.extend([0.0, 1.0, 1.0, 0.0, 0.0]);
        let q = [-2.0 * z_nom[0], -2.0 * z_nom[1], -2.0 * ESCAPE_WEIGHT];

        let solver = match self.solvers.entry(m) {
            std::collections::hash_map::Entry::Occupied(e) => {
                let solver = e.into_mut();
                let updated = solver
                    .update_q(&q.to_vec())
                    .and_then(|_| solver.update_A(&self.a_values))
                    .and_then(|_| solver.update_b(&self.b_values));
                if updated.is_err() {
                    return Err(BrakeReason::SolverFailed("data update refused".into()));
                }
                solver
            }
            std::collections::hash_map::Entry::Vacant(v) => {
                match new_solver(&self.config, m, &q, &self.a_values, &self.b_values) {
                    Some(solver) => v.insert(solver),
                    None => return Err(BrakeReason::SolverFailed("setup failed".into())),
                }
            }
        };
        solver.solve();
        let sol = &solver.solution;
        match sol.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => {}
            other => return Err(BrakeReason::SolverFailed(format!("{other:?}"))),
        }
        let (mut z, mut t) = ([sol.x[0], sol.x[1]], sol.x[2].clamp(0.0, 1.0));
        let iterations = sol.iterations;
        if !(z[0].is_finite() && z[1].is_finite() && sol.x[2].is_finite()) {
            return Err(BrakeReason::BadSolution);
        }
        let worst = |z: [f64; 2], t: f64, rows: &[Row]| {
            rows.iter()
                .map(|r| r.slack(z, t))
                .fold(1.0 - z[0].hypot(z[1]), f64::min)
        };
        let violation = worst(z, t, &self.rows);
        if violation < -FEASIBILITY_TOLERANCE {
            // Degenerate scenes (crowds packed inside each other's safety distances) end on
            // `AlmostSolved` answers a hair outside some constraint. The feasible set is
            // convex and holds (0, 0), so the point is pulled back along the segment to it:
            // the escape level first, then the speed, to the first point inside every row.
            if violation < -REPAIR_LIMIT {
                return Err(BrakeReason::BadSolution);
            }
            (z, t) = pull_inside(&self.rows, z, t);
            if worst(z, t, &self.rows) < -FEASIBILITY_TOLERANCE {
                return Err(BrakeReason::BadSolution);
            }
        }
        Ok(Solution {
            z,
            escape_level: if t < MIN_ESCAPE_LEVEL { 0.0 } else { t },
            iterations,
        })
    }
}

fn new_solver(
    config: &SafetyConfig,
    m: usize,
    q: &[f64; 3],
    a_values: &[f64],
    b: &[f64],
) -> Option<DefaultSolver<f64>> {
    let rows = m + 5;
    let p = CscMatrix::new(
        3,
        3,
        vec![0, 1, 2, 3],
        vec![0, 1, 2],
        vec![2.0, 2.0, 2.0 * ESCAPE_WEIGHT],
    );
    let rowval: Vec<usize> = (0..3).flat_map(|_| 0..rows).collect();
    let a = CscMatrix::new(
        rows,
        3,
        vec![0, rows, 2 * rows, 3 * rows],
        rowval,
        a_values.to_vec(),
    );
    let cones: Vec<SupportedConeT<f64>> = vec![NonnegativeConeT(m + 2), SecondOrderConeT(3)];
    let settings = DefaultSettings {
        verbose: false,
        max_iter: config.max_iterations,
        // No wall-clock limit: the answer must not depend on machine load.
        time_limit: f64::INFINITY,
        // Keep the problem's structure fixed so later ticks can update the data in place;
        // rows are already normalised, so equilibration buys nothing.
        presolve_enable: false,
        input_sparse_dropzeros: false,
        equilibrate_enable: false,
        ..DefaultSettings::default()
    };
    DefaultSolver::new(&p, q, &a, b, &cones, settings).ok()
}

/// Largest violation of a normalised constraint (0.13 mm/s at the E-puck2's top speed) that
/// is pulled back inside rather than refused.
const REPAIR_LIMIT: f64 = 1e-3;

/// The point of the segment from `(z, t)` to the always feasible `(0, 0)` that is closest to
/// `(z, t)` and inside every row and the speed disc: the escape level is lowered until every
/// escape row holds at `z`, then the velocity (with the level) is scaled until every
/// barrier row holds and the speed bound too.
fn pull_inside(rows: &[Row], z: [f64; 2], t: f64) -> ([f64; 2], f64) {
    let along = |r: &Row| r.a[0] * z[0] + r.a[1] * z[1];
    let mut t = t;
    for r in rows.iter().filter(|r| r.escape > 0.0) {
        if t * r.escape > along(r) {
            t = (along(r) / r.escape).max(0.0);
        }
    }
    let mut scale: f64 = 1.0 / z[0].hypot(z[1]).max(1.0);
    for r in rows {
        let rate = along(r) - t * r.escape;
        if rate < 0.0 {
            // slack(s) = s * rate + beta >= 0.
            scale = scale.min(r.beta / -rate);
        }
    }
    let scale = scale.clamp(0.0, 1.0) * (1.0 - 1e-9);
    ([z[0] * scale, z[1] * scale], t * scale)
}

/// Directions of the shifted retries of a degenerate QP.
const SHIFTS: [(f32, f32); 4] = [(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)];

fn hold() -> SafetyOutput {
    SafetyOutput {
        status: FilterStatus::Holding,
        ..brake(BrakeReason::BadSolution)
    }
}

/// An extra distance (a neighbour's, the pose age's) is a finite number of metres, >= 0.
fn usable_extra(m: f32) -> bool {
    m.is_finite() && m >= 0.0
}

/// The QP's rows of one scene, each barrier `grad . u >= -rhs` normalised to
/// `(grad / |grad|) . z >= -rhs / (|grad| s)` on the speed-scaled velocity `z`.
struct Rows<'r> {
    rows: &'r mut Vec<Row>,
    max_speed: f64,
    max_escape: f64,
}

impl Rows<'_> {
    fn push(&mut self, id: ConstraintId, grad: Vec2, rhs: f64) {
        let g = ((grad.x as f64).powi(2) + (grad.y as f64).powi(2)).sqrt();
        let a = [grad.x as f64 / g, grad.y as f64 / g];
        let beta = rhs / (g * self.max_speed);
        if beta < 0.0 {
            // Violated: demand the escape the robot can deliver.
            self.rows.push(Row {
                id,
                a,
                beta: 0.0,
                escape: (-beta).min(self.max_escape),
            });
        } else if beta < 1.0 {
            self.rows.push(Row {
                id,
                a,
                beta,
                escape: 0.0,
            });
        }
        // beta >= 1: satisfied everywhere inside the speed disc, left out.
    }
}

/// The pairwise barriers with every neighbour (and, inside the pair distance, the bodies').
fn neighbour_rows(
    c: &SafetyConfig,
    input: &SafetyInput<'_>,
    p: Point,
    rows: &mut Rows<'_>,
) -> Result<(), BrakeReason> {
    let centre = input.pose.position();
    let gamma = c.barrier_gain as f64;
    for (j, n) in input.neighbours.iter().enumerate() {
        let id = ConstraintId::Neighbour(j);
        if !n.pose.is_valid()
            || n.velocity.is_some_and(|v| !is_finite(&v))
            || !usable_extra(n.extra_distance_m)
        {
            return Err(BrakeReason::InvalidInput);
        }
        let extra = n.extra_distance_m as f64;
        let ds = c.pair_safety_distance() as f64 + extra;
        let share = if n.cooperative {
            c.cooperative_share as f64
        } else {
            1.0
        };
        // The projected points' barrier keeps the bodies apart only while it holds. Inside
        // the pair distance a barrier on the axle centres keeps the bodies from touching
        // while they separate; once the projected points have crossed (each lies beyond
        // the other, as after a push into contact), it alone separates the bodies. The
        // centre moves with `f (f . u)` (f the heading): this barrier is linear in u too.
        let dc = centre - n.pose.position();
        let dc2 = dc.norm_squared() as f64;
        let q = n.pose.position() + n.pose.forward() * c.projection_distance_m;
        if dc2 < ds * ds {
            if dc2 < 1e-12 {
                return Err(BrakeReason::Overlap(id));
            }
            let f = input.pose.forward();
            let along = f.dot(&dc);
            if along.abs() > 1e-6 {
                let reach = c.body_safety_distance() as f64 + extra;
                let rhs = share * gamma * (dc2 - reach * reach);
                rows.push(ConstraintId::Body(j), f * (2.0 * along), rhs);
            }
            if (p - q).dot(&dc) < 0.0 {
                continue;
            }
        }
        let d = p - q;
        let dist2 = d.norm_squared() as f64;
        // Coinciding projected points have no gradient: separate the bodies instead.
        let grad = if dist2 > 1e-12 {
            d * 2.0
        } else {
            dc.normalize() * 1e-6
        };
        let mut rhs = share * gamma * (dist2 - ds * ds);
        if !n.cooperative
            && let Some(v) = n.velocity
        {
            rhs -= grad.dot(&v) as f64;
        }
        rows.push(id, grad, rhs);
    }
    Ok(())
}

/// The barriers of the static obstacles, `dobj` from the projected point `p`.
fn obstacle_rows(
    c: &SafetyConfig,
    obstacles: &[Obstacle],
    p: Point,
    dobj: f64,
    rows: &mut Rows<'_>,
) -> Result<(), BrakeReason> {
    let gamma = c.barrier_gain as f64;
    for (k, o) in obstacles.iter().enumerate() {
        let id = ConstraintId::Obstacle(k);
        if !obstacle_finite(o) {
            return Err(BrakeReason::InvalidInput);
        }
        match *o {
            Obstacle::Circle { centre, radius } => {
                let d = p - centre;
                let dist2 = d.norm_squared() as f64;
                if dist2 < 1e-12 {
                    return Err(BrakeReason::Overlap(id));
                }
                let reach = radius as f64 + dobj;
                rows.push(id, d * 2.0, gamma * (dist2 - reach * reach));
            }
            Obstacle::Box { .. } => {
                // Linear barrier on the signed distance, defined inside the box too.
                let Some(normal) = o.outward_normal(p) else {
                    return Err(BrakeReason::Overlap(id));
                };
                let h = o.signed_distance(p) as f64 - dobj;
                rows.push(id, normal, gamma * h);
            }
        }
    }
    Ok(())
}

/// The four walls' barriers, `dobj` from the projected point `p`.
fn wall_rows(
    c: &SafetyConfig,
    arena: &Arena,
    p: Point,
    dobj: f64,
    rows: &mut Rows<'_>,
) -> Result<(), BrakeReason> {
    if !(is_finite(&arena.min.coords) && is_finite(&arena.max.coords)) {
        return Err(BrakeReason::InvalidInput);
    }
    let gamma = c.barrier_gain as f64;
    let walls = [
        (Wall::East, arena.max.x - p.x, Vec2::new(-1.0, 0.0)),
        (Wall::West, p.x - arena.min.x, Vec2::new(1.0, 0.0)),
        (Wall::North, arena.max.y - p.y, Vec2::new(0.0, -1.0)),
        (Wall::South, p.y - arena.min.y, Vec2::new(0.0, 1.0)),
    ];
    for (wall, point_gap, inward) in walls {
        let h = point_gap as f64 - dobj;
        rows.push(ConstraintId::Wall(wall), inward, gamma * h);
    }
    Ok(())
}

fn brake(reason: BrakeReason) -> SafetyOutput {
    SafetyOutput {
        velocity: Vec2::zeros(),
        intervened: true,
        status: FilterStatus::Braking(reason),
        active: Vec::new(),
        constraints: 0,
        violated: 0,
        escape_level: 0.0,
        sidestep: false,
        settled: false,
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
