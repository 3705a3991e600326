//! Decentralised collision avoidance with control barrier functions, solved with clarabel.
//!
//! Each robot runs its own [`SafetyFilter`]. The filter works on the single-integrator
//! velocity `u` of the robot's *projected point*, a distance `l` ahead of the wheel axle
//! (Wang, Ames and Egerstedt's barrier certificates, as on the Robotarium), and solves
//!
//! ```text
//! minimise   ||u - u_nom||^2
//! subject to 2 (p - q_j) . u >= -share * gamma * h_j      every neighbour j  (h_j = ||p - q_j||^2 - Ds^2)
//!            2 (p - c_k) . u >= -gamma * h_k              every obstacle k   (h_k = ||p - c_k||^2 - Do^2)
//!            -n_w . u        >= -gamma * h_w              every arena wall w (h_w = distance to wall - Dw)
//!            ||u|| <= max_speed
//! ```
//!
//! Cooperative neighbours take half of each pairwise constraint (`share = 1/2`); a
//! non-cooperative one (a person, another team's robot) leaves all of it to this robot,
//! and its velocity, when known, is subtracted. Constraints that no admissible `u` can
//! violate are left out of the QP, so far-away objects cost nothing.
//!
//! # Invariant
//!
//! [`SafetyFilter::filter`] never returns an unfiltered command: when the input is not
//! finite, bodies already overlap, the QP is infeasible, or the solver fails or returns a
//! non-finite or constraint-violating answer, the output is a braking command (zero
//! velocity) with the reason in [`FilterStatus`]. Because every constraint admits `u = 0`
//! while no body overlaps, scaling a safe velocity down (as wheel saturation does) keeps it safe.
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
//! });
//! assert!(out.intervened && out.velocity.x < 0.12);
//! ```

mod filter;
mod output;

pub use filter::{Arena, NeighbourState, SafetyConfig, SafetyFilter, SafetyInput};
pub use output::{BrakeReason, ConstraintId, FilterStatus, SafetyOutput, Wall};
