//! One module per subcommand.

pub mod demo;
mod safe_team;
pub mod sim;
