//! End-to-end tests: one harness, one module per area.

mod epuck;
mod safety_closed_loop;
mod safety_properties;
mod swarm;
