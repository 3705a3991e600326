//! hcswarm's simulated world on the network, the stand-in for the floor in tests, demos and
//! benchmarks.
//!
//! - [`SimNode`]: the bundled simulator as a Zenoh node, lock-step or real time, whose robots
//!   the runtime drives through `hcswarm_adapters::SimAdapter`.
//! - [`EpuckEmulator`]: E-puck2 robots emulated over the simulator's dynamics, speaking the
//!   firmware's Wi-Fi protocol on TCP and publishing the poses a capture system would, so
//!   the hardware adapter (`hcswarm_adapters::epuck`) runs without robots.
//!
//! Architecture invariant: nothing a robot's runtime links depends on this crate; it is
//! the world's side of the wire only.

pub mod epuck_emulator;
pub mod node;

pub use epuck_emulator::{EmulatorConfig, EpuckEmulator, LinkLoss};

/// Why the simulated world could not start or go on.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    /// The swarm name or a robot id is no key chunk.
    #[error(transparent)]
    Name(#[from] hcswarm_core::InvalidChunk),
    /// The simulator refused the task.
    #[error(transparent)]
    Sim(#[from] hcswarm_sim::SimError),
    /// The team and the robot ids (or the emulator's addresses) disagree.
    #[error("{0}")]
    Team(String),
    /// A robot's port cannot be bound.
    #[error("binding {addr}: {source}")]
    Bind {
        addr: std::net::SocketAddr,
        #[source]
        source: std::io::Error,
    },
    /// Zenoh refused the session, a declaration or a publication, or closed.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// The runtimes were not all listening within the ready timeout.
    #[error("{0}")]
    NotReady(String),
    /// The world's thread panicked.
    #[error("the emulator's world panicked")]
    Panicked,
}
pub use hcswarm_task::default_robot_ids;
pub use node::{SimNode, SimNodeConfig, SimNodeReport, StepMode};
