//! Decentralised collision avoidance with control barrier functions, solved with clarabel.
//!
//! Each robot runs its own [`SafetyFilter`]. The filter works on the single-integrator
//! velocity `u` of the robot's *projected point*, a distance `l` ahead of the wheel axle
//! (Wang, Ames and Egerstedt's barrier certificates, as on the Robotarium), and solves
//!
//! ```text
//! minimise   ||u - u_nom||^2 + W (1 - t)^2
//! subject to 2 (p - q_j) . u >= -share * gamma * h_j      every neighbour j  (h_j = ||p - q_j||^2 - Ds^2)
//!            grad h_k . u    >= -gamma * h_k              every obstacle k   (circles: squared distance; boxes: signed distance)
//!            -n_w . u        >= -gamma * h_w              every arena wall w (h_w = distance to wall - Dw)
//!            ||u|| <= max_speed,  0 <= t <= 1
//! ```
//!
//! for every barrier that holds (`h >= 0`). A barrier already violated (inside the safety
//! distance, after a push or a sensing error) instead demands escape along its normal at
//! `t` times the rate `gamma |h|` asks for, capped at `max_escape_fraction * max_speed`: a
//! rate the robot can deliver, so the QP is always feasible (`u = 0, t = 0`) and, with the
//! large weight `W`, escapes as fast as the capped demand allows whenever any admissible
//! velocity increases every violated barrier.
//!
//! Cooperative neighbours take half of each pairwise constraint (`share = 1/2`); a
//! non-cooperative one (a person, another team's robot) leaves all of it to this robot,
//! and its velocity, when known, is subtracted. Constraints that no admissible `u` can
//! violate are left out of the QP, so far-away objects cost nothing.
//!
//! Symmetric scenes (robots swapping places through one point) stall a decentralised
//! filter; when a neighbour or obstacle cuts the robot's progress below half its nominal
//! speed, the filter also solves for the nominal turned right and keeps the answer that
//! moves the robot more. Every robot turning the same way turns a stand-off into a
//! roundabout.
//!
//! # Invariants
//!
//! - [`SafetyFilter::filter`] never returns an unfiltered command: when the input is not
//!   finite, or no separating direction exists, the output is a braking command (zero
//!   velocity) with the reason in [`FilterStatus`]; when the solver fails or returns a
//!   non-finite or constraint-violating answer, the scene shifted by
//!   [`DEGENERATE_SHIFT_M`] is solved instead, and failing that the robot holds
//!   ([`FilterStatus::Holding`], zero velocity).
//! - The deadlock rule keeps a little history (its hysteresis): the same sequence of
//!   scenes gives the same answers.
//! - While every barrier holds, every constraint admits `u = 0`, so scaling a safe velocity
//!   down (as wheel saturation does) keeps it safe; with violated barriers, scaling down
//!   keeps the escape's direction and only slows it.
//! - The solver stops on its iteration limit, never on a clock: the same scene gives the
//!   same answer however loaded the machine is.
//!
//! ```
//! use hcswarm_core::{Vec2, pose};
//! use hcswarm_safety::{NeighbourState, SafetyConfig, SafetyFilter, SafetyInput};
//!
//! let mut filter = SafetyFilter::new(SafetyConfig::default());
//! let me = pose(0.0, 0.0, 0.0);
//! let other = NeighbourState::cooperative(pose(0.2, 0.0, std::f32::consts::PI));
//! let out = filter.filter(&SafetyInput {
//!     pose: me,
//!     nominal: Vec2::new(0.12, 0.0), // full speed straight at the neighbour
//!     neighbours: &[other],
//!     obstacles: &[],
//!     arena: None,
//!     pose_age_margin_m: 0.0,
//! });
//! assert!(out.intervened && out.velocity.x < 0.12);
//! ```

mod filter;
mod output;

pub use filter::{
    Arena, InvalidSafetyConfig, NeighbourState, SafetyConfig, SafetyFilter, SafetyInput,
};
pub use output::{BrakeReason, ConstraintId, FilterStatus, SafetyOutput, Wall};

/// How far a degenerate scene is shifted for its retries (0.1 mm): far below the margin and
/// any sensing error, enough to break an exact tie between constraints.
pub const DEGENERATE_SHIFT_M: f32 = 1e-4;
