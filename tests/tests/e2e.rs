//! End-to-end tests: one harness, one module per area.

mod chaos;
mod epuck;
mod fuzz_corpus;
mod safety_closed_loop;
mod safety_properties;
mod swarm;
