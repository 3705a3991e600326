//! One module per subcommand.

pub mod demo;
pub mod epuck_emulator;
pub mod experiment;
pub mod models;
pub mod policy_server;
pub mod record;
pub mod runtime;
pub mod sim;
pub mod sim_node;
pub mod train;
pub mod view;
pub mod zenoh_pki;
pub mod zenoh_router;

use clap::Args;
use hcswarm_transport::{TlsIdentity, UserCredentials, ZenohEndpoints, ZenohSecurity};
use std::path::PathBuf;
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
    /// Zenoh endpoints to connect to [default: tcp/127.0.0.1:7447, or tls/127.0.0.1:7447
    /// with a TLS identity].
    #[arg(long)]
    pub connect: Vec<String>,
    /// Zenoh's low-latency transport (every process of the swarm must use it too). Opt-in:
    /// Zenoh 1.10 can deadlock on it while peers connect; run it with
    /// ZENOH_RUNTIME='(rx: (worker_threads: 4))' (docs/runtime.md, "Latency").
    #[arg(long)]
    pub low_latency: bool,
    /// peer: mesh with the other processes (they meet at --connect and then link directly);
    /// client: connect to Zenoh routers only and listen nowhere (a router in the middle).
    #[arg(long, value_enum, default_value_t = ZenohMode::Peer)]
    pub zenoh_mode: ZenohMode,
    #[command(flatten)]
    pub security: ZenohSecurityArgs,
}

/// `--zenoh-mode`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ZenohMode {
    Peer,
    Client,
}

impl From<ZenohMode> for hcswarm_transport::SessionMode {
    fn from(mode: ZenohMode) -> Self {
        match mode {
            ZenohMode::Peer => Self::Peer,
            ZenohMode::Client => Self::Client,
        }
    }
}

/// The policy server's default endpoint, `tls/` with a TLS identity, `tcp/` otherwise: where
/// it listens and the other processes connect when no endpoint is given.
pub fn default_endpoint(security: &ZenohSecurity) -> String {
    let scheme = if security.tls.is_some() { "tls" } else { "tcp" };
    format!("{scheme}/127.0.0.1:7447")
}

impl ZenohArgs {
    /// The Zenoh settings, with the default endpoint to connect to (the policy server's).
    pub fn endpoints(&self) -> ZenohEndpoints {
        let security = self.security.security();
        let mut connect = self.connect.clone();
        if connect.is_empty() {
            connect.push(default_endpoint(&security));
        }
        let mut zenoh = ZenohEndpoints::new(&self.listen, &connect);
        zenoh.low_latency = self.low_latency;
        zenoh.mode = self.zenoh_mode.into();
        zenoh.security = security;
        zenoh
    }
}

/// How a process's Zenoh session is locked down (docs/runtime.md, "A locked-down Zenoh").
/// `hcswarm zenoh-pki` writes a swarm's certificates and access-control list.
#[derive(Args, Clone, Debug, Default)]
pub struct ZenohSecurityArgs {
    /// Mutual TLS with the certificates of this directory (`hcswarm zenoh-pki`): `ca.pem`,
    /// and `<identity>.pem` / `<identity>.key` of --zenoh-identity. Endpoints must then be tls/...
    #[arg(long, env = "HCSWARM_ZENOH_TLS_DIR", requires = "zenoh_identity")]
    pub zenoh_tls_dir: Option<PathBuf>,
    /// This process's identity: its certificate's common name (robot-0, policy-server,
    /// sim-node, capture-bridge, router, observer).
    #[arg(long, env = "HCSWARM_ZENOH_IDENTITY", requires = "zenoh_tls_dir")]
    pub zenoh_identity: Option<String>,
    /// The swarm's access-control list (a JSON5 `access_control` object; `hcswarm zenoh-pki`
    /// writes `acl.json5`). Needs TLS. Without it, any peer of the swarm's authority may
    /// publish anything.
    #[arg(long, env = "HCSWARM_ZENOH_ACL", requires = "zenoh_tls_dir")]
    pub zenoh_acl: Option<PathBuf>,
    /// User name this session presents on the links it opens (with --zenoh-password-file).
    #[arg(long, env = "HCSWARM_ZENOH_USER", requires = "zenoh_password_file")]
    pub zenoh_user: Option<String>,
    /// A file whose first line is the password of --zenoh-user.
    #[arg(long, env = "HCSWARM_ZENOH_PASSWORD_FILE", requires = "zenoh_user")]
    pub zenoh_password_file: Option<PathBuf>,
    /// `user:password` lines: who may open a link to this session. Without it, no password
    /// is asked of peers that connect here.
    #[arg(long, env = "HCSWARM_ZENOH_USERS_FILE")]
    pub zenoh_users_file: Option<PathBuf>,
    /// Largest Zenoh message accepted, in bytes (longer ones are dropped).
    #[arg(long, default_value_t = hcswarm_transport::MAX_MESSAGE_BYTES)]
    pub zenoh_max_message_bytes: usize,
}

impl ZenohSecurityArgs {
    pub fn security(&self) -> ZenohSecurity {
        ZenohSecurity {
            tls: self
                .zenoh_tls_dir
                .as_ref()
                .zip(self.zenoh_identity.as_ref())
                .map(|(dir, identity)| TlsIdentity::in_dir(dir, identity)),
            user: self
                .zenoh_user
                .clone()
                .zip(self.zenoh_password_file.clone())
                .map(|(user, password_file)| UserCredentials {
                    user,
                    password_file,
                }),
            users_file: self.zenoh_users_file.clone(),
            access_control: self.zenoh_acl.clone(),
            max_message_bytes: Some(self.zenoh_max_message_bytes),
        }
    }
}
