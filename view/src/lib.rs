//! The live view: a swarm drawn in the browser from its own Zenoh topics, and model control
//! through the policy server's admin API.
//!
//! [`View::start`] subscribes to the swarm's ground truth (`sim/state`, `sim/scene`,
//! `sim/episode`), capture poses (`mocap/*/pose`), every runtime's status and the policy
//! server's answers (`robot/*/{status,action}`), keeps one [`Live`] picture of it, and serves
//! one page (embedded in the binary: no CDN, no build step) on a local HTTP address:
//!
//! | path | what |
//! |---|---|
//! | `GET /` | the page: a canvas and a side panel, in plain JavaScript |
//! | `GET /events` | server-sent events, one [`Snapshot`] as JSON every [`FRAME_PERIOD`] |
//! | `GET /api/state` | the current [`Snapshot`] once |
//! | `GET /api/models` | the policy server's bundles, versions and active one |
//! | `POST /api/activate` | `{"name", "version"}`: activates that version |
//! | `POST /api/rollback` | activates the previously active version |
//!
//! The admin token stays in this process: the page asks the view, the view asks the policy
//! server with the token. A refused action comes back with the server's own error. The
//! POST routes need the header `x-hcswarm-view: 1`, which a page of another origin cannot
//! send without a CORS preflight this server never answers, so another site open in the
//! same browser cannot swap models.

mod live;
mod proxy;
mod server;

pub use live::{
    EpisodeView, Live, ObstacleView, PoseSource, RobotView, SceneView, Snapshot, TRAIL_LENGTH,
    agreement,
};

use hcswarm_core::{
    ActionMsg, EpisodeMsg, PoseMsg, RobotTopic, SceneMsg, SimStateMsg, StatusMsg, SwarmKeys,
    WireMessage,
};
use server::{Shared, lock, router};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// How often the page gets a new frame (20 frames/s).
pub const FRAME_PERIOD: Duration = Duration::from_millis(50);

/// Starting the view failed.
#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    #[error("{0}")]
    Config(String),
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("serving the view on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
}

/// Where the policy server's admin API is, and its token (kept server-side).
#[derive(Clone, Debug)]
pub struct AdminLink {
    /// Base URL, e.g. `http://127.0.0.1:8000`.
    pub url: String,
    /// Bearer token for activation and rollback; without it those are refused here.
    pub token: Option<String>,
}

/// What a view runs with.
#[derive(Clone, Debug)]
pub struct ViewConfig {
    pub swarm: String,
    /// The HTTP address to serve on; port 0 picks a free one.
    pub http: SocketAddr,
    /// The policy server to control; without it the page shows no model panel.
    pub admin: Option<AdminLink>,
    /// The scene drawn until the swarm sends its own (`sim/scene`): real robots under a
    /// capture bridge have no simulator, so their arena comes from the task's configuration.
    pub scene: Option<SceneMsg>,
}

impl ViewConfig {
    /// Swarm `swarm` on `127.0.0.1:8080`, no admin link, no fallback scene.
    pub fn new(swarm: &str) -> Self {
        Self {
            swarm: swarm.to_owned(),
            http: SocketAddr::from(([127, 0, 0, 1], 8080)),
            admin: None,
            scene: None,
        }
    }
}

/// A running view; [`View::shutdown`] stops it.
pub struct View {
    addr: SocketAddr,
    shared: Arc<Shared>,
    stop: tokio::sync::watch::Sender<bool>,
    server: tokio::task::JoinHandle<()>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl View {
    /// Subscribes `session` to the swarm and serves the page on `config.http`.
    pub async fn start(session: &zenoh::Session, config: ViewConfig) -> Result<Self, ViewError> {
        let keys = SwarmKeys::new(&config.swarm).map_err(|e| ViewError::Config(e.to_string()))?;
        let http = reqwest::Client::builder()
            .timeout(Duration::from_secs(10))
            .build()
            .map_err(|e| ViewError::Config(format!("the admin client: {e}")))?;
        let shared = Arc::new(Shared {
            swarm: config.swarm.clone(),
            live: Mutex::new(Live::new(config.scene)),
            admin: config.admin,
            http,
        });
        let sim = |name: &str| keys.sim(name).map_err(|e| ViewError::Config(e.to_string()));
        let mut subscribers = Vec::new();
        let zenoh = |e: zenoh::Error| ViewError::Zenoh(e.to_string());
        macro_rules! subscribe {
            ($key:expr, $ty:ty, |$live:ident, $msg:ident| $body:expr) => {{
                let s = shared.clone();
                subscribers.push(
                    session
                        .declare_subscriber($key)
                        .callback(move |sample| {
                            let decoded = <$ty>::from_bytes(&sample.payload().to_bytes());
                            let mut $live = lock(&s);
                            match decoded {
                                Ok($msg) => $body,
                                Err(_) => $live.on_dropped(),
                            }
                        })
                        .await
                        .map_err(zenoh)?,
                );
            }};
        }
        subscribe!(sim("state")?, SimStateMsg, |live, msg| live
            .on_sim_state(&msg, Instant::now()));
        subscribe!(sim("scene")?, SceneMsg, |live, msg| live.on_scene(msg));
        subscribe!(sim("episode")?, EpisodeMsg, |live, msg| live
            .on_episode(msg));
        subscribe!(keys.all_mocap_poses(), PoseMsg, |live, msg| live
            .on_capture_pose(&msg, Instant::now()));
        subscribe!(
            keys.all_robots(RobotTopic::Status),
            StatusMsg,
            |live, msg| { live.on_status(msg, Instant::now()) }
        );
        subscribe!(
            keys.all_robots(RobotTopic::Action),
            ActionMsg,
            |live, msg| { live.on_action(msg) }
        );

        let listener = tokio::net::TcpListener::bind(config.http)
            .await
            .map_err(|source| ViewError::Bind {
                addr: config.http,
                source,
            })?;
        let addr = listener.local_addr().map_err(|source| ViewError::Bind {
            addr: config.http,
            source,
        })?;
        let (stop, mut stopped) = tokio::sync::watch::channel(false);
        let app = router(shared.clone(), stopped.clone());
        let server = tokio::spawn(async move {
            let serve = axum::serve(listener, app).with_graceful_shutdown(async move {
                let _ = stopped.wait_for(|s| *s).await;
            });
            if let Err(e) = serve.await {
                tracing::error!("the view's HTTP server stopped: {e}");
            }
        });
        Ok(Self {
            addr,
            shared,
            stop,
            server,
            _subscribers: subscribers,
        })
    }

    /// The address the page is served on.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The page's URL.
    pub fn url(&self) -> String {
        format!("http://{}/", self.addr)
    }

    /// The picture now, as the page gets it.
    pub fn snapshot(&self) -> Snapshot {
        self.shared.snapshot()
    }

    /// Stops serving (open event streams end) and leaves the swarm.
    pub async fn shutdown(self) {
        let _ = self.stop.send(true);
        let _ = self.server.await;
    }
}
