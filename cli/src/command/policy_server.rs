//! `hcswarm policy-server`: serve a swarm's robots until interrupted.

use anyhow::{Context, Result};
use clap::Args;
use hcswarm_policy_server::{PolicyServer, ServerConfig, ZenohEndpoints};
use std::net::SocketAddr;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct PolicyServerArgs {
    /// A bundle directory to push into the repository and activate at start-up.
    #[arg(long)]
    pub bundle: Option<PathBuf>,
    /// Admin API address (loopback by default; expose it only behind a proxy you trust).
    #[arg(long, default_value = "127.0.0.1:8686")]
    pub admin: SocketAddr,
    /// Bearer token for mutating admin calls.
    #[arg(long, env = "HCSWARM_TOKEN", hide_env_values = true)]
    pub token: String,
    /// Swarm whose robots to serve.
    #[arg(long, default_value = "default")]
    pub swarm: String,
    /// Robots to serve, comma-separated; every robot of the swarm when absent.
    #[arg(long, value_delimiter = ',')]
    pub robots: Option<Vec<String>>,
    /// Repository directory; it keeps bundles and the active choice across restarts.
    #[arg(long, default_value = "policy-repository")]
    pub repository: PathBuf,
    /// Zenoh endpoints to listen on [default in peer mode: tcp/127.0.0.1:7447, or
    /// tls/127.0.0.1:7447 with a TLS identity; none in client mode].
    #[arg(long)]
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to.
    #[arg(long)]
    pub connect: Vec<String>,
    /// Zenoh's low-latency transport (every process of the swarm must use it too). Opt-in:
    /// Zenoh 1.10 can deadlock on it while peers connect; run it with
    /// ZENOH_RUNTIME='(rx: (worker_threads: 4))' (docs/runtime.md, "Latency").
    #[arg(long)]
    pub low_latency: bool,
    /// peer: the swarm's peers meet at this server's endpoint; client: connect to Zenoh
    /// routers only (--connect) and listen nowhere.
    #[arg(long, value_enum, default_value_t = super::ZenohMode::Peer)]
    pub zenoh_mode: super::ZenohMode,
    #[command(flatten)]
    pub security: super::ZenohSecurityArgs,
    /// Largest upload accepted, in MiB.
    #[arg(long, default_value_t = 64)]
    pub max_upload_mib: usize,
    /// Serve with failover under this name (unique in the swarm): of the servers started
    /// with a name, the longest-running answers and the others stand by hot, taking over
    /// when it goes; each is swapped through its own admin API [default: no failover,
    /// always answers].
    #[arg(long)]
    pub failover: Option<String>,
    /// Infer every robot on its own (batch 1) instead of batching the robots that arrive
    /// together: a robot's action then depends on its own observation and history alone,
    /// to the bit, so a lock-step run repeats itself; costs the batching's throughput
    /// [default: off, batched].
    #[arg(long)]
    pub reproducible: bool,
}

impl PolicyServerArgs {
    /// The Zenoh settings, with the peer-mode default listener.
    pub fn endpoints(&self) -> ZenohEndpoints {
        let security = self.security.security();
        let mut listen = self.listen.clone();
        if listen.is_empty() && self.zenoh_mode == super::ZenohMode::Peer {
            listen.push(super::default_endpoint(&security));
        }
        let mut zenoh = ZenohEndpoints::new(&listen, &self.connect);
        zenoh.low_latency = self.low_latency;
        zenoh.mode = self.zenoh_mode.into();
        zenoh.security = security;
        zenoh
    }
}

pub fn run(args: PolicyServerArgs) -> Result<()> {
    let zenoh = args.endpoints();
    let mut config = ServerConfig::new(&args.swarm, args.repository, &args.token);
    config.initial_bundle = args.bundle;
    config.admin_addr = args.admin;
    config.robots = args.robots;
    config.max_upload_bytes = args.max_upload_mib << 20;
    config.failover = args.failover;
    config.reproducible = args.reproducible;
    config.zenoh = zenoh;
    let runtime = tokio::runtime::Runtime::new().context("starting the async runtime")?;
    runtime.block_on(async move {
        let server = PolicyServer::start(config)
            .await
            .context("starting the policy server")?;
        let role = if server.serving() {
            "serving"
        } else {
            "standing by with"
        };
        match server.active() {
            Some((name, version)) => println!(
                "{role} {name}/{version}; admin API on http://{}",
                server.admin_addr
            ),
            None => println!(
                "no active bundle yet; push one to http://{}",
                server.admin_addr
            ),
        }
        super::signalled().await;
        println!("shutting down");
        server.shutdown().await;
        Ok(())
    })
}
