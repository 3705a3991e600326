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
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// A flag set on the first SIGINT or SIGTERM (what `docker stop` and systemd send), so a
/// process that drives wheels stops them before it exits. A second signal ends the process
/// at once.
pub fn stop_on_signals() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .expect("a signal runtime");
        rt.block_on(async {
            use tokio::signal::unix::{SignalKind, signal};
            let mut term = signal(SignalKind::terminate()).expect("a SIGTERM handler");
            let mut int = signal(SignalKind::interrupt()).expect("a SIGINT handler");
            tokio::select! {
                _ = term.recv() => tracing::info!("SIGTERM: stopping"),
                _ = int.recv() => tracing::info!("SIGINT: stopping"),
            }
            flag.store(true, Ordering::Relaxed);
            tokio::select! {
                _ = term.recv() => {},
                _ = int.recv() => {},
            }
            std::process::exit(130);
        });
    });
    stop
}

/// Waits (async) for the first SIGINT or SIGTERM.
pub async fn signalled() {
    use tokio::signal::unix::{SignalKind, signal};
    let mut term = signal(SignalKind::terminate()).expect("a SIGTERM handler");
    let mut int = signal(SignalKind::interrupt()).expect("a SIGINT handler");
    tokio::select! {
        _ = term.recv() => {},
        _ = int.recv() => {},
    }
}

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
