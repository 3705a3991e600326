//! One module per subcommand.

pub mod demo;
pub mod epuck_emulator;
pub mod experiment;
pub mod models;
pub mod policy_server;
pub mod runtime;
pub mod sim;
pub mod sim_node;
pub mod train;

use clap::Args;
use hcswarm_transport::ZenohEndpoints;

/// The swarm and Zenoh flags of every process that joins a swarm as a peer.
#[derive(Args, Clone, Debug)]
pub struct ZenohArgs {
    /// Swarm name, the second chunk of every key.
    #[arg(long, default_value = "default")]
    pub swarm: String,
    /// Zenoh endpoints to listen on.
    #[arg(long)]
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to.
    #[arg(long, default_value = "tcp/127.0.0.1:7447")]
    pub connect: Vec<String>,
    /// Zenoh's low-latency transport (every process of the swarm must use it too). Opt-in:
    /// Zenoh 1.10 can deadlock on it while peers connect; run it with
    /// ZENOH_RUNTIME='(rx: (worker_threads: 4))' (docs/runtime.md, "Latency").
    #[arg(long)]
    pub low_latency: bool,
}

impl ZenohArgs {
    pub fn endpoints(&self) -> ZenohEndpoints {
        let mut zenoh = ZenohEndpoints::new(&self.listen, &self.connect);
        zenoh.low_latency = self.low_latency;
        zenoh
    }
}
