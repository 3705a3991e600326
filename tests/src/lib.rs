//! Helpers for hcswarm's end-to-end tests and closed-loop benchmarks.
//!
//! - [`reference`](mod@reference): the safety filter's constraints derived from its documentation,
//!   independently of its code, with an exact 2-D solver to check it against.
//! - [`fuzz`]: the bodies of the fuzz targets in `fuzz/`, which the corpus regression
//!   test runs too.
//! - [`scenes`]: robots with the simulator's dynamics driven by go-to-goal commands, each
//!   through its own safety filter: ring swaps and adversarial crowds.

pub mod fuzz;
pub mod reference;
pub mod scenes;
