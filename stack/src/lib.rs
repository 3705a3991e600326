//! A whole swarm as a library value, on one host.
//!
//! [`StackBuilder`] composes the parts the other crates provide, the way tokio's runtime
//! `Builder` or zenoh's `Config` + `open` do: a hub session on a loopback port the OS picks
//! (read back), the simulated world ([`World`]: the simulator node, the E-puck2 emulator, or
//! none), a policy server serving a bundle, one runtime with its own safety filter per robot
//! (each with a Zenoh session of its own, or many over one), the live view and the MCAP
//! recorder. [`StackBuilder::start`] returns a [`Stack`]: the endpoints, the admin URL, the
//! recording's path, what the swarm reports ([`Tap`]), handles for the faults tests inject,
//! and [`Stack::shutdown`], which stops the wheels first.
//!
//! `hcswarm demo`, the end-to-end tests and the whole-system benchmarks all build through it,
//! so a test exercises what a user runs.
//!
//! ```no_run
//! use hcswarm_core::Task;
//! use hcswarm_stack::StackBuilder;
//! use hcswarm_task::TaskConfig;
//!
//! let mut stack = StackBuilder::new("lab", TaskConfig::new(Task::Navigation, 3))
//!     .bundle("models/mappo-navigation-3/1")
//!     .episodes(Some(2))
//!     .start()
//!     .unwrap();
//! let world = stack.wait_world().unwrap();
//! let report = stack.shutdown().unwrap();
//! println!("{} episodes, {} robot-ticks", world.episodes.len(), report.robot_ticks());
//! ```
//!
//! Architecture invariant: the stack composes and never decides: what a robot drives on is
//! its runtime's, what the server answers is the server's; the stack only starts, wires,
//! watches and stops them.

mod builder;
mod fleet;
mod handle;
mod tap;

pub use builder::{
    AdapterContext, AdapterFactory, SESSION_PER_ROBOT_UP_TO, Sessions, StackBuilder, World,
};
pub use handle::{MessageAccount, Stack, StackReport};
pub use hcswarm_runtime::FleetOutcome;
pub use tap::{Tap, TapState};

/// Why a swarm could not start or stop cleanly.
#[derive(Debug, thiserror::Error)]
pub enum StackError {
    /// The task cannot make a world.
    #[error(transparent)]
    Task(#[from] hcswarm_task::TaskError),
    /// The builder's options contradict each other.
    #[error("{0}")]
    Config(String),
    /// A Zenoh session or declaration failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// The process could not make the async runtime or a temporary folder.
    #[error("{what}: {source}")]
    Io {
        what: &'static str,
        #[source]
        source: std::io::Error,
    },
    /// The policy server did not start.
    #[error("starting the policy server: {0}")]
    Server(#[from] hcswarm_policy_server::StartError),
    /// The policy server refused a bundle to upload.
    #[error("uploading {dir}: {why}")]
    Upload { dir: String, why: String },
    /// The live view did not start.
    #[error("starting the view: {0}")]
    View(#[from] hcswarm_view::ViewError),
    /// The recorder could not start or finish.
    #[error("recording into {path}: {source}")]
    Record {
        path: String,
        #[source]
        source: hcswarm_record::RecordError,
    },
    /// The simulated world failed (the simulator node or the emulator).
    #[error("the simulated world: {0}")]
    World(#[from] hcswarm_sim_node::NodeError),
    /// A thread of the stack panicked.
    #[error("{0} panicked")]
    Panicked(&'static str),
}

fn zenoh_error(e: zenoh::Error) -> StackError {
    StackError::Zenoh(e.to_string())
}
