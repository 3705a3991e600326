//! One module per subcommand.

pub mod demo;
pub mod models;
pub mod policy_server;
pub mod runtime;
pub mod sim;
pub mod sim_node;
pub mod train;
