//! hcswarm's policy server: runs the active model bundle for the robots it serves over
//! Zenoh, and swaps bundles live through an HTTP admin API.
//!
//! - [`PolicyServer::start`] opens the repository, activates the start-up bundle, joins
//!   Zenoh, starts the inference worker and serves the admin API.
//! - [`Engine`](hcswarm_inference::Engine): a loaded bundle (tract), checked against the
//!   bundle contract.
//! - [`Repository`]: bundles on disk, crash-safe.
//! - [`admin::router`]: the axum router, testable without a socket.

pub mod admin;
pub mod client;
mod failover;
mod metrics;
mod repository;
mod service;

pub use hcswarm_core::ObservationHistory;
pub use hcswarm_transport::{ZenohEndpoints, zenoh_config};
pub use metrics::{DropReason, Hop, Metrics};
pub use repository::{BundleId, IndexEntry, Repository, RepositoryError, RepositoryState};
pub use service::{ActiveBundle, MAX_BATCH, MAX_ROBOTS, SLOT_DEPTH, ServiceShared, agent_index};

use admin::AdminState;
use hcswarm_core::{RobotTopic, SwarmKeys};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

/// Everything the server needs to start.
#[derive(Clone, Debug)]
pub struct ServerConfig {
    /// Swarm whose robots to serve.
    pub swarm: String,
    /// Take part in failover under this name (a key chunk, unique in the swarm): of the
    /// swarm's policy servers with a name, the longest-running one answers and the others
    /// stand by hot (every inference, no answer), taking over when its liveliness token
    /// goes. By default none: this server always answers.
    pub failover: Option<String>,
    /// Robots to serve; `None` serves every robot of the swarm (the histories of at most
    /// [`MAX_ROBOTS`], the longest silent forgotten first). With bundles that have
    /// one actor per agent index, a robot's position in this list is its index; without a
    /// list, the number its id ends with.
    pub robots: Option<Vec<String>>,
    /// Repository directory.
    pub repository: PathBuf,
    /// A bundle directory pushed into the repository and activated at start-up.
    pub initial_bundle: Option<PathBuf>,
    /// Admin API address. By default 127.0.0.1:8686 (loopback only).
    pub admin_addr: SocketAddr,
    /// Bearer token for mutating admin calls.
    pub token: String,
    /// Largest upload accepted, in bytes. By default 64 MiB.
    pub max_upload_bytes: usize,
    /// Zenoh endpoints.
    pub zenoh: ZenohEndpoints,
    /// Infer every robot on its own (batch 1) instead of batching the robots that arrive
    /// together, so a robot's action depends on its own observation and history alone, to
    /// the bit, whatever else arrived with it: a lock-step run then repeats itself. Costs
    /// the batching's throughput. By default off.
    pub reproducible: bool,
}

impl ServerConfig {
    /// Defaults for serving `swarm` from `repository`.
    pub fn new(swarm: &str, repository: PathBuf, token: &str) -> Self {
        Self {
            swarm: swarm.to_owned(),
            failover: None,
            robots: None,
            repository,
            initial_bundle: None,
            admin_addr: SocketAddr::from(([127, 0, 0, 1], 8686)),
            token: token.to_owned(),
            max_upload_bytes: 64 << 20,
            zenoh: ZenohEndpoints::default(),
            reproducible: false,
        }
    }
}

/// Why the server could not start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error("invalid configuration: {0}")]
    Config(String),
    #[error(transparent)]
    Repository(#[from] RepositoryError),
    #[error("start-up bundle refused: {0}")]
    Bundle(String),
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("admin API cannot bind {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
}

/// A running server.
pub struct PolicyServer {
    /// Where the admin API listens.
    pub admin_addr: SocketAddr,
    shared: Arc<ServiceShared>,
    shutdown: Option<tokio::sync::oneshot::Sender<()>>,
    http: Option<tokio::task::JoinHandle<()>>,
    worker: Option<std::thread::JoinHandle<()>>,
    inbox: Arc<service::Inbox>,
    subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    failover: Option<failover::Membership>,
    session: zenoh::Session,
}

impl PolicyServer {
    /// Starts the server; see the crate docs.
    pub async fn start(config: ServerConfig) -> Result<Self, StartError> {
        if config.token.is_empty() {
            return Err(StartError::Config(
                "the admin token must not be empty".into(),
            ));
        }
        let keys = SwarmKeys::new(&config.swarm).map_err(|e| StartError::Config(e.to_string()))?;
        let repository = Repository::open(&config.repository)?;
        let shared = Arc::new(ServiceShared {
            active: Default::default(),
            metrics: Metrics::default(),
            last_observation: Default::default(),
            fault: Default::default(),
            serving: std::sync::atomic::AtomicBool::new(config.failover.is_none()),
            reproducible: config.reproducible,
        });
        let state = Arc::new(AdminState {
            service: shared.clone(),
            repository,
            token: config.token.clone(),
            lock: tokio::sync::Mutex::new(()),
            uploads: tokio::sync::Semaphore::new(admin::MAX_CONCURRENT_UPLOADS),
            max_upload_bytes: config.max_upload_bytes,
        });
        Self::restore(&state, config.initial_bundle.as_deref()).await?;

        let zconfig = zenoh_config(&config.zenoh).map_err(|e| StartError::Zenoh(e.to_string()))?;
        let session = zenoh::open(zconfig)
            .await
            .map_err(|e| StartError::Zenoh(e.to_string()))?;
        for endpoint in hcswarm_transport::loopback::bound_endpoints(&session) {
            tracing::info!("zenoh listening on {endpoint}");
        }
        let inbox = Arc::new(service::Inbox::default());
        let key_exprs: Vec<String> = match &config.robots {
            Some(robots) => robots
                .iter()
                .map(|r| keys.robot(r, RobotTopic::Obs))
                .collect::<Result<_, _>>()
                .map_err(|e| StartError::Config(e.to_string()))?,
            None => vec![keys.all_robots(RobotTopic::Obs)],
        };
        let mut subscribers = Vec::new();
        for key in key_exprs {
            let (inbox, shared, keys) = (inbox.clone(), shared.clone(), keys.clone());
            let sub = session
                .declare_subscriber(key)
                .callback(move |sample| {
                    let payload = sample.payload().to_bytes();
                    if let Some(inc) = service::decode_sample(
                        &keys,
                        sample.key_expr().as_str(),
                        &payload,
                        &shared.metrics,
                    ) {
                        shared.metrics.observations.inc();
                        inbox.push(inc, &shared.metrics);
                    }
                })
                .await
                .map_err(|e| StartError::Zenoh(e.to_string()))?;
            subscribers.push(sub);
        }
        let failover = match &config.failover {
            Some(name) => Some(
                failover::join(&session, &keys, name, shared.clone(), inbox.clone())
                    .await
                    .map_err(|e| StartError::Zenoh(e.to_string()))?,
            ),
            None => None,
        };
        let worker = service::Worker::new(
            shared.clone(),
            session.clone(),
            keys,
            config.robots.clone().unwrap_or_default(),
        );
        let worker = std::thread::Builder::new()
            .name("hcswarm-inference".into())
            .spawn({
                let inbox = inbox.clone();
                move || worker.run(&inbox)
            })
            .expect("spawning the inference thread");

        let listener = tokio::net::TcpListener::bind(config.admin_addr)
            .await
            .map_err(|source| StartError::Bind {
                addr: config.admin_addr,
                source,
            })?;
        let admin_addr = listener.local_addr().map_err(|source| StartError::Bind {
            addr: config.admin_addr,
            source,
        })?;
        let (shutdown, signal) = tokio::sync::oneshot::channel::<()>();
        let app = admin::router(state);
        let http = tokio::spawn(async move {
            let serve = axum::serve(listener, app).with_graceful_shutdown(async {
                let _ = signal.await;
            });
            if let Err(e) = serve.await {
                tracing::error!("admin API stopped: {e}");
            }
        });
        tracing::info!(
            "policy server: admin API on http://{admin_addr}, swarm {}",
            config.swarm
        );
        Ok(Self {
            admin_addr,
            shared,
            shutdown: Some(shutdown),
            http: Some(http),
            worker: Some(worker),
            inbox,
            subscribers,
            failover,
            session,
        })
    }

    /// Activates the start-up bundle, or the persisted choice.
    async fn restore(
        state: &Arc<AdminState>,
        initial: Option<&std::path::Path>,
    ) -> Result<(), StartError> {
        if let Some(dir) = initial {
            let (bundle, _) =
                admin::validate_dir(dir, None).map_err(|e| StartError::Bundle(e.message))?;
            let id = Repository::id(&bundle.manifest.name, &bundle.manifest.version)?;
            if !state.repository.contains(&id) {
                let staging = state.repository.staging_dir()?;
                for (name, bytes) in &bundle.files {
                    std::fs::write(staging.join(name), bytes)
                        .map_err(|e| StartError::Bundle(e.to_string()))?;
                }
                let manifest =
                    serde_json::to_vec_pretty(&bundle.manifest).expect("manifest serialises");
                std::fs::write(staging.join("manifest.json"), manifest)
                    .map_err(|e| StartError::Bundle(e.to_string()))?;
                state.repository.commit(&staging, &id)?;
            }
            admin::activate(state, &id)
                .await
                .map_err(|e| StartError::Bundle(e.message))?;
            return Ok(());
        }
        let repo_state = state.repository.state()?;
        if let Some(id) = repo_state.active.clone() {
            match admin::validate_dir(&state.repository.bundle_dir(&id), None) {
                Ok((bundle, engine)) => {
                    state.service.active.store(Some(Arc::new(ActiveBundle {
                        engine,
                        name: bundle.manifest.name.clone(),
                        version: bundle.manifest.version.clone(),
                    })));
                    tracing::info!("restored active bundle {id}");
                }
                Err(e) => tracing::error!(
                    "persisted active bundle {id} cannot serve: {}; not ready",
                    e.message
                ),
            }
        }
        Ok(())
    }

    /// Whether this server answers now (always without failover).
    /// The Zenoh endpoints the server listens on, with the ports it was given (a server
    /// listening on `tcp/127.0.0.1:0` is reached at the first).
    pub fn zenoh_listening(&self) -> Vec<String> {
        hcswarm_transport::loopback::bound_endpoints(&self.session)
    }

    pub fn serving(&self) -> bool {
        self.shared
            .serving
            .load(std::sync::atomic::Ordering::Acquire)
    }

    /// The server's metrics.
    pub fn metrics(&self) -> &Metrics {
        &self.shared.metrics
    }

    /// The active bundle's name and version.
    pub fn active(&self) -> Option<(String, String)> {
        self.shared
            .active
            .load()
            .as_ref()
            .map(|a| (a.name.clone(), a.version.clone()))
    }

    /// Stops serving: no new observations, queued ones answered, admin API closed.
    pub async fn shutdown(mut self) {
        if self.failover.take().is_some() {
            // Hand over first: the standby takes over while this one still answers (a tick
            // answered by both is applied once: the runtime takes the first answer).
            tokio::time::sleep(std::time::Duration::from_millis(50)).await;
        }
        for sub in self.subscribers.drain(..) {
            let _ = sub.undeclare().await;
        }
        self.inbox.close();
        if let Some(worker) = self.worker.take() {
            let _ = tokio::task::spawn_blocking(move || worker.join()).await;
        }
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        if let Some(http) = self.http.take() {
            let _ = http.await;
        }
        let _ = self.session.close().await;
    }
}
