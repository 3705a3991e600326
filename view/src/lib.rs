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

use axum::extract::State;
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use hcswarm_core::{
    ActionMsg, EpisodeMsg, Obstacle, PoseExt, PoseMsg, RobotMode, RobotTopic, SceneMsg,
    SimStateMsg, StatusMsg, SwarmKeys, WireMessage,
};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap, VecDeque};
use std::convert::Infallible;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

/// How often the page gets a new frame (20 frames/s).
pub const FRAME_PERIOD: Duration = Duration::from_millis(50);

/// Positions kept per robot for its trail (4 s at 10 Hz).
pub const TRAIL_LENGTH: usize = 40;

/// Finished episodes the page lists.
const EPISODES_KEPT: usize = 50;

/// How long a robot shows as filtered after its status reported new interventions.
const FILTER_HIGHLIGHT: Duration = Duration::from_millis(1500);

/// After this long without a status, a robot's mode shows as unknown.
const STATUS_STALE: Duration = Duration::from_secs(3);

const INDEX_HTML: &str = include_str!("../static/index.html");
const VIEW_JS: &str = include_str!("../static/view.js");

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

/// One robot as the view knows it.
#[derive(Clone, Debug, Default)]
struct RobotLive {
    pose: Option<[f32; 3]>,
    trail: VecDeque<[f32; 2]>,
    status: Option<(StatusMsg, Instant)>,
    filtered_until: Option<Instant>,
    action: Option<ActionMsg>,
    late: bool,
}

impl RobotLive {
    fn set_pose(&mut self, x: f32, y: f32, theta: f32) {
        self.pose = Some([x, y, theta]);
        if self.trail.len() == TRAIL_LENGTH {
            self.trail.pop_front();
        }
        self.trail.push_back([x, y]);
    }
}

/// Where the poses come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PoseSource {
    /// The simulator's ground truth.
    Simulator,
    /// A motion-capture bridge (or the E-puck2 emulator).
    Capture,
}

/// Everything the view has heard of the swarm.
#[derive(Debug, Default)]
pub struct Live {
    scene: Option<SceneMsg>,
    source: Option<PoseSource>,
    robots: BTreeMap<String, RobotLive>,
    episode: u64,
    step: u32,
    frames: u64,
    steps_total: u64,
    contacts_episode: u64,
    contacts_total: u64,
    prey: Option<[f32; 2]>,
    target: Option<[f32; 3]>,
    episodes: VecDeque<EpisodeMsg>,
    /// Messages that did not decode.
    dropped: u64,
    last_sim_state: Option<Instant>,
}

/// The scene as the page draws it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SceneView {
    pub task: String,
    pub half_extent: f32,
    pub obstacles: Vec<ObstacleView>,
    pub sensing_radius: f32,
    pub robot_radius: f32,
}

/// An obstacle as the page draws it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum ObstacleView {
    Circle { x: f32, y: f32, r: f32 },
    Box { x: f32, y: f32, hx: f32, hy: f32 },
}

/// One robot as the page draws it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobotView {
    pub id: String,
    /// `[x, y, heading]`, metres and radians, when a pose was heard.
    pub pose: Option<[f32; 3]>,
    pub trail: Vec<[f32; 2]>,
    /// `running`, `stopped`, or `unknown` (no status in 3 s).
    pub mode: String,
    pub reason: Option<String>,
    /// The safety filter changed this robot's command since its previous status.
    pub filtering: bool,
    pub interventions: u64,
    pub ticks: u64,
    /// The runtime's sensing-to-wheels latency, p50 and p99, ms.
    pub latency_ms: Option<[f32; 2]>,
    pub bundle: Option<String>,
    /// Consensus class per layer of the last answer (HC-MARL bundles; empty otherwise).
    pub classes: Vec<u32>,
    /// Its command for the last simulator tick was late (it held still).
    pub late: bool,
}

/// One frame of the page: the whole picture, as JSON.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    pub swarm: String,
    pub source: Option<String>,
    pub scene: Option<SceneView>,
    pub episode: u64,
    pub step: u32,
    /// Simulator states received.
    pub frames: u64,
    /// Ticks stepped since the view started.
    pub steps_total: u64,
    pub contacts_episode: u64,
    pub contacts_total: u64,
    pub prey: Option<[f32; 2]>,
    /// `[x, y, radius]` of Navigation's target region.
    pub target: Option<[f32; 3]>,
    pub robots: Vec<RobotView>,
    /// Per consensus layer, the share of robots in that layer's most common class.
    pub agreement: Vec<f32>,
    /// Finished episodes, oldest first (the last 50).
    pub episodes: Vec<EpisodeView>,
    /// Whether the page may offer model control.
    pub admin: bool,
    pub dropped: u64,
}

/// A finished episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeView {
    pub episode: u64,
    pub steps: u32,
    pub success: bool,
    pub collisions: u32,
    pub late_ticks: u32,
}

fn scene_view(scene: &SceneMsg) -> SceneView {
    SceneView {
        task: scene.task.to_string(),
        half_extent: scene.half_extent,
        obstacles: scene
            .obstacles
            .iter()
            .map(|o| match *o {
                Obstacle::Circle { centre, radius } => ObstacleView::Circle {
                    x: centre.x,
                    y: centre.y,
                    r: radius,
                },
                Obstacle::Box {
                    centre,
                    half_extents,
                } => ObstacleView::Box {
                    x: centre.x,
                    y: centre.y,
                    hx: half_extents.x,
                    hy: half_extents.y,
                },
            })
            .collect(),
        sensing_radius: scene.sensing_radius,
        robot_radius: scene.robot_radius,
    }
}

impl Live {
    /// A view of nothing yet, drawing `scene` until the swarm sends one.
    pub fn new(scene: Option<SceneMsg>) -> Self {
        Self {
            scene,
            ..Self::default()
        }
    }

    fn robot(&mut self, id: &str) -> &mut RobotLive {
        if !self.robots.contains_key(id) {
            self.robots.insert(id.to_owned(), RobotLive::default());
        }
        self.robots.get_mut(id).expect("just inserted")
    }

    /// The simulator's state after a tick.
    pub fn on_sim_state(&mut self, msg: &SimStateMsg, now: Instant) {
        if msg.episode != self.episode || msg.step < self.step {
            self.contacts_episode = 0;
            for robot in self.robots.values_mut() {
                robot.trail.clear();
            }
        }
        self.source = Some(PoseSource::Simulator);
        self.last_sim_state = Some(now);
        self.episode = msg.episode;
        self.step = msg.step;
        self.frames += 1;
        self.steps_total += 1;
        let contacts = u64::from(msg.robot_contacts) + u64::from(msg.obstacle_contacts);
        self.contacts_episode += contacts;
        self.contacts_total += contacts;
        self.prey = msg.prey.map(|p| [p.x, p.y]);
        self.target = msg.target.map(|t| [t.centre.x, t.centre.y, t.radius]);
        for (id, pose) in msg.robots.iter().zip(&msg.poses) {
            let p = pose.position();
            let heading = pose.heading();
            let late = msg.late_robots.contains(id);
            let robot = self.robot(id);
            robot.set_pose(p.x, p.y, heading);
            robot.late = late;
        }
    }

    /// A pose measured by a capture bridge; ignored while the simulator's truth arrives.
    pub fn on_capture_pose(&mut self, msg: &PoseMsg, now: Instant) {
        if self
            .last_sim_state
            .is_some_and(|t| now.duration_since(t) < Duration::from_secs(1))
        {
            return;
        }
        self.source = Some(PoseSource::Capture);
        let p = msg.pose.position();
        if msg.body == "prey" {
            self.prey = Some([p.x, p.y]);
        } else {
            let heading = msg.pose.heading();
            self.robot(&msg.body).set_pose(p.x, p.y, heading);
        }
    }

    /// The static world of the current episode.
    pub fn on_scene(&mut self, msg: SceneMsg) {
        self.target = msg.target.map(|t| [t.centre.x, t.centre.y, t.radius]);
        self.scene = Some(msg);
    }

    /// An episode's end.
    pub fn on_episode(&mut self, msg: EpisodeMsg) {
        if self.episodes.len() == EPISODES_KEPT {
            self.episodes.pop_front();
        }
        self.episodes.push_back(msg);
    }

    /// A runtime's status.
    pub fn on_status(&mut self, msg: StatusMsg, now: Instant) {
        let robot = self.robot(&msg.robot.clone());
        let before = robot.status.as_ref().map(|(s, _)| s.interventions);
        if before.is_some_and(|b| msg.interventions > b) {
            robot.filtered_until = Some(now + FILTER_HIGHLIGHT);
        }
        robot.status = Some((msg, now));
    }

    /// The policy server's answer to a robot.
    pub fn on_action(&mut self, msg: ActionMsg) {
        let id = msg.robot.clone();
        self.robot(&id).action = Some(msg);
    }

    /// A message that did not decode.
    pub fn on_dropped(&mut self) {
        self.dropped += 1;
    }

    /// The picture at `now`.
    pub fn snapshot(&self, swarm: &str, admin: bool, now: Instant) -> Snapshot {
        let robots: Vec<RobotView> = self
            .robots
            .iter()
            .map(|(id, r)| {
                let status = r
                    .status
                    .as_ref()
                    .filter(|(_, at)| now.duration_since(*at) < STATUS_STALE);
                RobotView {
                    id: id.clone(),
                    pose: r.pose,
                    trail: r.trail.iter().copied().collect(),
                    mode: match status.map(|(s, _)| s.mode) {
                        Some(RobotMode::Running) => "running",
                        Some(RobotMode::Stopped) => "stopped",
                        None => "unknown",
                    }
                    .to_owned(),
                    reason: status.and_then(|(s, _)| s.reason.clone()),
                    filtering: r.filtered_until.is_some_and(|t| now < t),
                    interventions: r.status.as_ref().map_or(0, |(s, _)| s.interventions),
                    ticks: r.status.as_ref().map_or(0, |(s, _)| s.ticks),
                    latency_ms: r.status.as_ref().and_then(|(s, _)| {
                        s.latency
                            .iter()
                            .find(|l| l.stage == "total" && l.count > 0)
                            .map(|l| [l.p50_us / 1000.0, l.p99_us / 1000.0])
                    }),
                    bundle: r
                        .action
                        .as_ref()
                        .map(|a| format!("{}/{}", a.bundle, a.bundle_version)),
                    classes: r
                        .action
                        .as_ref()
                        .map_or_else(Vec::new, |a| a.classes.clone()),
                    late: r.late,
                }
            })
            .collect();
        Snapshot {
            swarm: swarm.to_owned(),
            source: self.source.map(|s| match s {
                PoseSource::Simulator => "simulator".to_owned(),
                PoseSource::Capture => "capture".to_owned(),
            }),
            scene: self.scene.as_ref().map(scene_view),
            episode: self.episode,
            step: self.step,
            frames: self.frames,
            steps_total: self.steps_total,
            contacts_episode: self.contacts_episode,
            contacts_total: self.contacts_total,
            prey: self.prey,
            target: self.target,
            agreement: agreement(&robots),
            robots,
            episodes: self
                .episodes
                .iter()
                .map(|e| EpisodeView {
                    episode: e.episode,
                    steps: e.steps,
                    success: e.success,
                    collisions: e.collisions,
                    late_ticks: e.late_ticks,
                })
                .collect(),
            admin,
            dropped: self.dropped,
        }
    }
}

/// Per layer, the share of robots (of those with classes) in the layer's most common class.
pub fn agreement(robots: &[RobotView]) -> Vec<f32> {
    let layers = robots.iter().map(|r| r.classes.len()).max().unwrap_or(0);
    (0..layers)
        .map(|layer| {
            let mut counts: HashMap<u32, usize> = HashMap::new();
            for r in robots {
                if let Some(&c) = r.classes.get(layer) {
                    *counts.entry(c).or_default() += 1;
                }
            }
            let total: usize = counts.values().sum();
            let top = counts.values().copied().max().unwrap_or(0);
            if total == 0 {
                0.0
            } else {
                top as f32 / total as f32
            }
        })
        .collect()
}

struct Shared {
    swarm: String,
    live: Mutex<Live>,
    admin: Option<AdminLink>,
    http: reqwest::Client,
}

impl Shared {
    fn snapshot(&self) -> Snapshot {
        self.live
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .snapshot(&self.swarm, self.admin.is_some(), Instant::now())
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

fn lock(shared: &Shared) -> std::sync::MutexGuard<'_, Live> {
    shared.live.lock().unwrap_or_else(PoisonError::into_inner)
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

fn router(shared: Arc<Shared>, stopped: tokio::sync::watch::Receiver<bool>) -> Router {
    Router::new()
        .route("/", get(|| async { Html(INDEX_HTML) }))
        .route(
            "/view.js",
            get(|| async {
                (
                    [(header::CONTENT_TYPE, "text/javascript; charset=utf-8")],
                    VIEW_JS,
                )
            }),
        )
        .route("/api/state", get(state_show))
        .route(
            "/events",
            get(move |State(shared): State<Arc<Shared>>| events(shared, stopped.clone())),
        )
        .route("/api/models", get(models_show))
        .route("/api/activate", post(model_activate))
        .route("/api/rollback", post(model_rollback))
        .with_state(shared)
}

async fn state_show(State(shared): State<Arc<Shared>>) -> Json<Snapshot> {
    Json(shared.snapshot())
}

async fn events(
    shared: Arc<Shared>,
    stopped: tokio::sync::watch::Receiver<bool>,
) -> Sse<impl futures_util::Stream<Item = Result<Event, Infallible>>> {
    let mut interval = tokio::time::interval(FRAME_PERIOD);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let stream = futures_util::stream::unfold(
        (shared, interval, stopped),
        |(shared, mut interval, mut stopped)| async move {
            tokio::select! {
                _ = interval.tick() => {}
                _ = stopped.wait_for(|s| *s) => return None,
            }
            let json = serde_json::to_string(&shared.snapshot()).unwrap_or_default();
            Some((Ok(Event::default().data(json)), (shared, interval, stopped)))
        },
    );
    Sse::new(stream).keep_alive(KeepAlive::default())
}

/// An answer of the view's API: the status and JSON body, the policy server's own when it
/// answered.
fn answer(status: StatusCode, body: serde_json::Value) -> Response {
    (status, Json(body)).into_response()
}

fn error(status: StatusCode, message: impl Into<String>) -> Response {
    answer(status, serde_json::json!({ "error": message.into() }))
}

/// Forwards one request to the admin API and answers with what it said.
async fn forward(request: reqwest::RequestBuilder, what: &str) -> Response {
    match request.send().await {
        Ok(response) => {
            let status =
                StatusCode::from_u16(response.status().as_u16()).unwrap_or(StatusCode::BAD_GATEWAY);
            match response.json::<serde_json::Value>().await {
                Ok(body) => answer(status, body),
                Err(e) => error(
                    StatusCode::BAD_GATEWAY,
                    format!("the policy server's answer to {what} is not JSON: {e}"),
                ),
            }
        }
        Err(e) => error(
            StatusCode::BAD_GATEWAY,
            format!("the policy server did not answer {what}: {e}"),
        ),
    }
}

fn admin_of(shared: &Shared) -> Result<&AdminLink, Response> {
    shared.admin.as_ref().ok_or_else(|| {
        error(
            StatusCode::NOT_FOUND,
            "this view has no policy server to control (start it with --admin-url)",
        )
    })
}

async fn models_show(State(shared): State<Arc<Shared>>) -> Response {
    let admin = match admin_of(&shared) {
        Ok(a) => a,
        Err(r) => return r,
    };
    let url = format!("{}/v2/repository/index", admin.url.trim_end_matches('/'));
    forward(shared.http.get(url), "the repository index").await
}

/// The POST routes' guard against requests from pages of other origins.
fn same_page(headers: &HeaderMap) -> Result<(), Response> {
    match headers.get("x-hcswarm-view").and_then(|v| v.to_str().ok()) {
        Some("1") => Ok(()),
        _ => Err(error(
            StatusCode::FORBIDDEN,
            "model control needs the header x-hcswarm-view: 1 (sent by the view's own page)",
        )),
    }
}

fn authorized(
    admin: &AdminLink,
    request: reqwest::RequestBuilder,
) -> Result<reqwest::RequestBuilder, Response> {
    match &admin.token {
        Some(token) => Ok(request.bearer_auth(token)),
        None => Err(error(
            StatusCode::FORBIDDEN,
            "this view has no admin token (start it with --admin-token-file)",
        )),
    }
}

/// A version to activate.
#[derive(Debug, Deserialize)]
struct Activate {
    name: String,
    version: String,
}

/// A chunk of a URL path: the admin API refuses anything that is not a valid name anyway.
fn path_chunk(value: &str) -> Result<&str, Response> {
    hcswarm_core::check_chunk("bundle name or version", value)
        .map(|()| value)
        .map_err(|e| error(StatusCode::BAD_REQUEST, e.to_string()))
}

async fn model_activate(
    State(shared): State<Arc<Shared>>,
    headers: HeaderMap,
    Json(body): Json<Activate>,
) -> Response {
    let result = async {
        same_page(&headers)?;
        let admin = admin_of(&shared)?;
        let url = format!(
            "{}/v2/repository/models/{}/versions/{}/activate",
            admin.url.trim_end_matches('/'),
            path_chunk(&body.name)?,
            path_chunk(&body.version)?
        );
        authorized(admin, shared.http.post(url))
    }
    .await;
    match result {
        Ok(request) => {
            tracing::info!(
                name = body.name,
                version = body.version,
                "activation from the view"
            );
            forward(request, "the activation").await
        }
        Err(r) => r,
    }
}

async fn model_rollback(State(shared): State<Arc<Shared>>, headers: HeaderMap) -> Response {
    let result = (|| {
        same_page(&headers)?;
        let admin = admin_of(&shared)?;
        let url = format!("{}/v2/repository/rollback", admin.url.trim_end_matches('/'));
        authorized(admin, shared.http.post(url))
    })();
    match result {
        Ok(request) => {
            tracing::info!("rollback from the view");
            forward(request, "the rollback").await
        }
        Err(r) => r,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hcswarm_core::{StageLatency, WIRE_VERSION, pose};

    fn status(robot: &str, interventions: u64) -> StatusMsg {
        StatusMsg {
            wire: WIRE_VERSION,
            robot: robot.into(),
            stamp_ns: 0,
            mode: RobotMode::Stopped,
            reason: Some("no fresh action".into()),
            ticks: 10,
            interventions,
            dropped: 0,
            stopped_ticks: 1,
            latency: vec![StageLatency {
                stage: "total".into(),
                count: 5,
                p50_us: 1500.0,
                p99_us: 4000.0,
                max_us: 5000.0,
            }],
        }
    }

    fn state(episode: u64, step: u32, x: f32) -> SimStateMsg {
        SimStateMsg {
            wire: WIRE_VERSION,
            episode,
            step,
            stamp_ns: 0,
            robots: vec!["a".into(), "b".into()],
            poses: vec![pose(x, 0.0, 0.5), pose(-x, 0.0, 0.0)],
            prey: None,
            target: None,
            robot_contacts: 1,
            obstacle_contacts: 0,
            late_robots: vec!["b".into()],
        }
    }

    #[test]
    fn states_build_trails_and_a_new_episode_clears_them() {
        let mut live = Live::new(None);
        let now = Instant::now();
        for step in 1..=(TRAIL_LENGTH as u32 + 5) {
            live.on_sim_state(&state(0, step, step as f32 * 0.01), now);
        }
        let snap = live.snapshot("s", false, now);
        assert_eq!(snap.robots.len(), 2);
        assert_eq!(snap.robots[0].trail.len(), TRAIL_LENGTH);
        assert_eq!(snap.robots[0].pose.unwrap()[2], 0.5);
        assert!(snap.robots[1].late && !snap.robots[0].late);
        assert_eq!(snap.contacts_episode, TRAIL_LENGTH as u64 + 5);
        live.on_sim_state(&state(1, 1, 0.0), now);
        let snap = live.snapshot("s", false, now);
        assert_eq!(snap.robots[0].trail.len(), 1);
        assert_eq!(snap.contacts_episode, 1);
        assert_eq!(snap.contacts_total, TRAIL_LENGTH as u64 + 6);
        assert_eq!(snap.source.as_deref(), Some("simulator"));
    }

    #[test]
    fn new_interventions_highlight_for_a_while_and_statuses_go_stale() {
        let mut live = Live::new(None);
        let t0 = Instant::now();
        live.on_status(status("a", 3), t0);
        assert!(!live.snapshot("s", false, t0).robots[0].filtering);
        live.on_status(status("a", 4), t0);
        let snap = live.snapshot("s", false, t0);
        assert!(snap.robots[0].filtering);
        assert_eq!(snap.robots[0].mode, "stopped");
        assert_eq!(snap.robots[0].latency_ms, Some([1.5, 4.0]));
        let later = t0 + STATUS_STALE + Duration::from_millis(1);
        let snap = live.snapshot("s", false, later);
        assert!(!snap.robots[0].filtering);
        assert_eq!(snap.robots[0].mode, "unknown");
    }

    #[test]
    fn capture_poses_give_way_to_the_simulator() {
        let mut live = Live::new(None);
        let t0 = Instant::now();
        let capture = |body: &str, x| PoseMsg {
            wire: WIRE_VERSION,
            body: body.into(),
            stamp_ns: 0,
            pose: pose(x, 1.0, 0.0),
        };
        live.on_capture_pose(&capture("a", 0.3), t0);
        live.on_capture_pose(&capture("prey", 0.7), t0);
        let snap = live.snapshot("s", false, t0);
        assert_eq!(snap.source.as_deref(), Some("capture"));
        assert_eq!(snap.robots[0].pose.unwrap()[0], 0.3);
        assert_eq!(snap.prey, Some([0.7, 1.0]));
        live.on_sim_state(&state(0, 1, 0.1), t0);
        live.on_capture_pose(&capture("a", 0.9), t0);
        assert_eq!(
            live.snapshot("s", false, t0).robots[0].pose.unwrap()[0],
            0.1
        );
    }

    #[test]
    fn agreement_is_the_modal_share_per_layer() {
        let robot = |classes: Vec<u32>| RobotView {
            id: String::new(),
            pose: None,
            trail: Vec::new(),
            mode: String::new(),
            reason: None,
            filtering: false,
            interventions: 0,
            ticks: 0,
            latency_ms: None,
            bundle: None,
            classes,
            late: false,
        };
        let robots = [
            robot(vec![1, 2]),
            robot(vec![1, 3]),
            robot(vec![0, 4]),
            robot(vec![1, 5]),
        ];
        assert_eq!(agreement(&robots), vec![0.75, 0.25]);
        assert!(agreement(&[robot(vec![])]).is_empty());
    }
}
