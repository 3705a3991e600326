//! The E-puck2 over Wi-Fi: the firmware's protocol, the link that speaks it, the adapter
//! that drives a robot with it (the emulator of the robot is `hcswarm_sim_node`'s).

pub mod adapter;
pub mod link;
pub mod protocol;

pub use adapter::{EpuckAdapter, EpuckConfig};
pub use link::{EpuckLink, LinkConfig};
