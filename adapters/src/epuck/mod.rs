//! The E-puck2 over Wi-Fi: the firmware's protocol, the link that speaks it, the adapter
//! that drives a robot with it, and an emulator of the robot.

pub mod adapter;
pub mod emulator;
pub mod link;
pub mod protocol;

pub use adapter::{EpuckAdapter, EpuckConfig};
pub use emulator::{EmulatorConfig, EpuckEmulator, LinkLoss};
pub use link::{EpuckLink, LinkConfig};
