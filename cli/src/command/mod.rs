//! One module per subcommand.

pub mod demo;
pub mod models;
pub mod policy_server;
pub mod sim;
pub mod train;
