//! [`StackBuilder`]: what a swarm is made of, with the defaults of `hcswarm demo`.

use crate::fleet::{Launcher, Member};
use crate::handle::{RunningWorld, Stack};
use crate::tap::{EpisodeCallback, Tap};
use crate::{StackError, zenoh_error};
use hcswarm_adapters::epuck::{EpuckAdapter, EpuckConfig};
use hcswarm_adapters::{RobotAdapter, SimAdapter};
use hcswarm_core::{EpisodeMsg, SwarmKeys};
use hcswarm_policy_server::{PolicyServer, ServerConfig};
use hcswarm_runtime::RuntimeConfig;
use hcswarm_sim_node::{EmulatorConfig, EpuckEmulator, SimNode, SimNodeConfig, StepMode};
use hcswarm_task::{Scene, TaskConfig, default_robot_ids};
use hcswarm_transport::ZenohEndpoints;
use hcswarm_transport::loopback::{open_hub, peer_of};
use hcswarm_view::{AdminLink, View, ViewConfig};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

/// What a robot's adapter is made from.
pub struct AdapterContext<'a> {
    /// The session the robot's runtime runs on.
    pub session: &'a zenoh::Session,
    pub config: &'a RuntimeConfig,
    /// Where the runtime serves its Prometheus metrics, when it does.
    pub metrics_addr: Option<SocketAddr>,
    /// The robot's place in the team (the world's robot order).
    pub index: usize,
    /// The E-puck2 emulator's address for this robot, with [`World::Emulator`].
    pub emulator: Option<SocketAddr>,
}

/// Makes a robot's adapter; an error stops that robot only.
pub type AdapterFactory =
    Arc<dyn Fn(&AdapterContext<'_>) -> Result<Box<dyn RobotAdapter>, String> + Send + Sync>;

/// The world the robots live in.
#[derive(Clone, Debug, Default)]
pub enum World {
    /// The simulator node over Zenoh; robots are `SimAdapter`s. The default.
    #[default]
    Simulator,
    /// The E-puck2 emulator over TCP with motion-capture poses on Zenoh; robots are
    /// `EpuckAdapter`s. The configuration's swarm, task and Zenoh endpoints are the stack's.
    Emulator(Box<EmulatorConfig>),
    /// No world: robots' adapters come from [`StackBuilder::adapter`].
    None,
}

/// How the robots' runtimes share Zenoh sessions.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Sessions {
    /// A session per robot up to [`SESSION_PER_ROBOT_UP_TO`] robots, as one process per
    /// robot has; one shared session beyond (a mesh of a thousand peers would cost a
    /// connection per pair), as `hcswarm runtime --robots` does. The default.
    #[default]
    Auto,
    /// A session and a thread per robot: each can be stopped on its own.
    PerRobot,
    /// One session for every robot, stepped by shared workers.
    Shared,
}

/// Teams up to this size get a Zenoh session per robot under [`Sessions::Auto`].
pub const SESSION_PER_ROBOT_UP_TO: usize = 10;

type RuntimeTweak = Arc<dyn Fn(&mut RuntimeConfig) + Send + Sync>;

/// A change to a part's configuration, applied once at start.
type Tweak<T> = Box<dyn FnOnce(&mut T)>;

/// Composes a swarm; [`StackBuilder::start`] runs it.
pub struct StackBuilder {
    swarm: String,
    task: TaskConfig,
    robots: Option<Vec<String>>,
    bundle: Option<PathBuf>,
    uploads: Vec<PathBuf>,
    server: bool,
    admin_token: String,
    real_time: bool,
    seed: u64,
    episodes: Option<u64>,
    action_deadline: Option<Duration>,
    low_latency: bool,
    sessions: Sessions,
    world: World,
    adapter: Option<AdapterFactory>,
    extra_robots: Vec<(String, AdapterFactory)>,
    tune_runtime: Vec<RuntimeTweak>,
    tune_server: Vec<Tweak<ServerConfig>>,
    tune_node: Vec<Tweak<SimNodeConfig>>,
    view: Option<ViewConfig>,
    record: Option<PathBuf>,
    on_episode: Option<EpisodeCallback>,
    world_stop: Option<Arc<AtomicBool>>,
    count_messages: bool,
    keep_first_episode: bool,
}

impl StackBuilder {
    /// A swarm named `swarm` on `task`: the simulator in lock-step, seed 1, one episode, a
    /// policy server (which needs [`StackBuilder::bundle`] to answer), a runtime per robot.
    pub fn new(swarm: &str, task: TaskConfig) -> Self {
        Self {
            swarm: swarm.to_owned(),
            task,
            robots: None,
            bundle: None,
            uploads: Vec::new(),
            server: true,
            admin_token: "stack".to_owned(),
            real_time: false,
            seed: 1,
            episodes: Some(1),
            action_deadline: None,
            low_latency: false,
            sessions: Sessions::Auto,
            world: World::Simulator,
            adapter: None,
            extra_robots: Vec::new(),
            tune_runtime: Vec::new(),
            tune_server: Vec::new(),
            tune_node: Vec::new(),
            view: None,
            record: None,
            on_episode: None,
            world_stop: None,
            count_messages: false,
            keep_first_episode: false,
        }
    }

    /// The team's robot ids. By default `robot-0` .. `robot-{N-1}` for the task's team.
    pub fn robots(mut self, ids: Vec<String>) -> Self {
        self.robots = Some(ids);
        self
    }

    /// The bundle the policy server serves from the start. By default none.
    pub fn bundle(mut self, dir: impl Into<PathBuf>) -> Self {
        self.bundle = Some(dir.into());
        self
    }

    /// Bundles uploaded through the admin API after start-up, not activated (the view's
    /// model panel swaps between them). By default none.
    pub fn upload(mut self, dirs: Vec<PathBuf>) -> Self {
        self.uploads = dirs;
        self
    }

    /// Whether the stack runs a policy server. By default it does; without one, the tests'
    /// own peers answer (or do not).
    pub fn policy_server(mut self, on: bool) -> Self {
        self.server = on;
        self
    }

    /// The admin API's bearer token. By default `stack`.
    pub fn admin_token(mut self, token: &str) -> Self {
        self.admin_token = token.to_owned();
        self
    }

    /// Step on the wall clock (the task's control period) instead of in lock-step. By
    /// default lock-step, where the policy server also infers each robot on its own so a
    /// run repeats itself to the bit.
    pub fn real_time(mut self, on: bool) -> Self {
        self.real_time = on;
        self
    }

    /// Seed of the first episode. By default 1.
    pub fn seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }

    /// Episodes the world runs (`None`: until stopped). By default 1.
    pub fn episodes(mut self, episodes: Option<u64>) -> Self {
        self.episodes = episodes;
        self
    }

    /// Longest wait for an action before a robot stops for the tick. By default 1 s in
    /// lock-step, where nothing else waits, and half the control period in real time.
    pub fn action_deadline(mut self, deadline: Duration) -> Self {
        self.action_deadline = Some(deadline);
        self
    }

    /// Zenoh's low-latency transport on every session. By default off.
    pub fn low_latency(mut self, on: bool) -> Self {
        self.low_latency = on;
        self
    }

    /// How robots share Zenoh sessions. By default [`Sessions::Auto`].
    pub fn sessions(mut self, sessions: Sessions) -> Self {
        self.sessions = sessions;
        self
    }

    /// The world the robots live in. By default the simulator node.
    pub fn world(mut self, world: World) -> Self {
        self.world = world;
        self
    }

    /// Makes every robot's adapter. By default the world's (`SimAdapter`, `EpuckAdapter`).
    pub fn adapter(
        mut self,
        factory: impl Fn(&AdapterContext<'_>) -> Result<Box<dyn RobotAdapter>, String>
        + Send
        + Sync
        + 'static,
    ) -> Self {
        self.adapter = Some(Arc::new(factory));
        self
    }

    /// One more robot outside the world, driven through `factory`'s adapter (its own
    /// session and thread), e.g. a real E-puck2 beside simulated ones.
    pub fn extra_robot(
        mut self,
        id: &str,
        factory: impl Fn(&AdapterContext<'_>) -> Result<Box<dyn RobotAdapter>, String>
        + Send
        + Sync
        + 'static,
    ) -> Self {
        self.extra_robots.push((id.to_owned(), Arc::new(factory)));
        self
    }

    /// Changes every robot's runtime configuration after the stack's defaults.
    pub fn runtime_config(
        mut self,
        tune: impl Fn(&mut RuntimeConfig) + Send + Sync + 'static,
    ) -> Self {
        self.tune_runtime.push(Arc::new(tune));
        self
    }

    /// Changes the policy server's configuration after the stack's defaults.
    pub fn server_config(mut self, tune: impl FnOnce(&mut ServerConfig) + 'static) -> Self {
        self.tune_server.push(Box::new(tune));
        self
    }

    /// Changes the simulator node's configuration after the stack's defaults.
    pub fn sim_config(mut self, tune: impl FnOnce(&mut SimNodeConfig) + 'static) -> Self {
        self.tune_node.push(Box::new(tune));
        self
    }

    /// Serves the live view (its admin link and fallback scene are the stack's). By
    /// default no view.
    pub fn view(mut self, config: ViewConfig) -> Self {
        self.view = Some(config);
        self
    }

    /// Records every message of the swarm into this MCAP file. By default no recording.
    pub fn record(mut self, path: impl Into<PathBuf>) -> Self {
        self.record = Some(path.into());
        self
    }

    /// Called with every finished episode as the hub hears it (the demo prints them).
    pub fn on_episode(mut self, callback: impl Fn(&EpisodeMsg) + Send + Sync + 'static) -> Self {
        self.on_episode = Some(Arc::new(callback));
        self
    }

    /// Counts every message of the swarm per key at the hub, from before any part starts
    /// ([`crate::TapState::message_counts`]; a recording's check). By default off: the hub
    /// then hears only statuses and the simulator's states and episodes.
    pub fn count_messages(mut self, on: bool) -> Self {
        self.count_messages = on;
        self
    }

    /// Keeps the simulator's states of the first episode ([`crate::StackReport::first_episode`],
    /// the demo's pictures). By default off: a large team's states are megabytes a second.
    pub fn keep_first_episode(mut self, on: bool) -> Self {
        self.keep_first_episode = on;
        self
    }

    /// The world stops when `flag` is set (a signal handler's). By default only
    /// [`Stack::stop_world`] and the shutdown stop it.
    pub fn world_stop(mut self, flag: Arc<AtomicBool>) -> Self {
        self.world_stop = Some(flag);
        self
    }

    /// Starts the swarm: the hub (and the recorder on it), the policy server, the world,
    /// the robots; returns once every part has started (the simulator node then waits until
    /// every robot's runtime listens before its first tick).
    pub fn start(mut self) -> Result<Stack, StackError> {
        self.task.validate()?;
        let keys = SwarmKeys::new(&self.swarm).map_err(|e| StackError::Config(e.to_string()))?;
        let robots = self
            .robots
            .clone()
            .unwrap_or_else(|| default_robot_ids(self.task.n_agents));
        if robots.len() != self.task.n_agents {
            return Err(StackError::Config(format!(
                "{} robot ids for a team of {}",
                robots.len(),
                self.task.n_agents
            )));
        }
        let (hub, hub_endpoint) = open_hub(self.low_latency).map_err(zenoh_error)?;
        let mut peer = peer_of(&hub_endpoint);
        peer.low_latency = self.low_latency;
        // The recorder and the tap listen before anything speaks.
        let recorder = self.start_recorder(&hub)?;
        let tap = Tap::start(
            &hub,
            &keys,
            self.on_episode.clone(),
            self.count_messages,
            self.keep_first_episode,
        )
        .map_err(zenoh_error)?;
        let tokio = tokio::runtime::Runtime::new().map_err(|source| StackError::Io {
            what: "starting the async runtime",
            source,
        })?;
        let (server, server_config, repository) = self.start_server(&tokio, &peer)?;
        let view = self.start_view(&tokio, &hub, server.as_ref(), &robots)?;
        // The emulator listens before the robots' adapters connect to it.
        let emulator = self.start_emulator(&robots, &peer)?;
        let addresses = emulator
            .as_ref()
            .map_or_else(Vec::new, |e| e.addresses().to_vec());
        let launcher = self.launcher(&robots, &peer, addresses)?;
        let fleets = self
            .fleet_groups(&robots)
            .iter()
            .map(|group| launcher.spawn(group))
            .collect::<Result<Vec<_>, _>>()?;
        let world_stop = self.world_stop.clone().unwrap_or_default();
        let started = Instant::now();
        let world = match emulator {
            Some(emulator) => RunningWorld::Emulator(Arc::new(emulator)),
            None => self.start_node(&robots, &peer, &world_stop)?,
        };
        Ok(Stack {
            swarm: self.swarm,
            task: self.task,
            robots,
            hub,
            hub_endpoint,
            low_latency: self.low_latency,
            tokio,
            server,
            server_config,
            _repository: repository,
            view,
            recorder,
            tap,
            fleets,
            stopped: Vec::new(),
            world,
            world_stop,
            started,
            world_wall: None,
            launcher,
        })
    }

    fn start_recorder(
        &self,
        hub: &zenoh::Session,
    ) -> Result<Option<(hcswarm_record::Recorder, PathBuf)>, StackError> {
        let Some(path) = &self.record else {
            return Ok(None);
        };
        let recorder =
            hcswarm_record::Recorder::start(hub, &self.swarm, path).map_err(|source| {
                StackError::Record {
                    path: path.display().to_string(),
                    source,
                }
            })?;
        Ok(Some((recorder, path.clone())))
    }

    /// The policy server on a repository of its own, with the bundles to upload in it.
    fn start_server(
        &mut self,
        tokio: &tokio::runtime::Runtime,
        peer: &ZenohEndpoints,
    ) -> Result<ServerParts, StackError> {
        if !self.server {
            return Ok((None, None, None));
        }
        let dir = tempfile::tempdir().map_err(|source| StackError::Io {
            what: "creating the policy repository",
            source,
        })?;
        let mut config = ServerConfig::new(&self.swarm, dir.path().to_owned(), &self.admin_token);
        config.initial_bundle = self.bundle.clone();
        config.admin_addr = SocketAddr::from(([127, 0, 0, 1], 0));
        config.zenoh = peer.clone();
        // Lock-step runs repeat themselves: a robot's answer must not depend on which robots
        // shared its batch (the last bit of a batched plan's arithmetic can).
        config.reproducible = !self.real_time;
        for tune in std::mem::take(&mut self.tune_server) {
            tune(&mut config);
        }
        let server = tokio.block_on(PolicyServer::start(config.clone()))?;
        upload_all(&server, &self.admin_token, &self.uploads)?;
        Ok((Some(server), Some(config), Some(dir)))
    }

    /// The view on the hub, linked to the server's admin API, with the task's scene.
    fn start_view(
        &mut self,
        tokio: &tokio::runtime::Runtime,
        hub: &zenoh::Session,
        server: Option<&PolicyServer>,
        robots: &[String],
    ) -> Result<Option<View>, StackError> {
        let Some(mut config) = self.view.take() else {
            return Ok(None);
        };
        config.swarm = self.swarm.clone();
        if config.admin.is_none()
            && let Some(s) = server
        {
            config.admin = Some(AdminLink {
                url: format!("http://{}", s.admin_addr),
                token: Some(self.admin_token.clone()),
            });
        }
        if config.scene.is_none() {
            let scene = Scene::for_task(&self.task, None);
            config.scene = Some(scene.message(&self.task, robots.to_vec()));
        }
        Ok(Some(tokio.block_on(View::start(hub, config))?))
    }

    fn start_emulator(
        &self,
        robots: &[String],
        peer: &ZenohEndpoints,
    ) -> Result<Option<EpuckEmulator>, StackError> {
        let World::Emulator(config) = &self.world else {
            return Ok(None);
        };
        let mut config = (**config).clone();
        config.swarm = self.swarm.clone();
        config.task = self.task.clone();
        config.robots = robots.to_vec();
        config.seed = self.seed;
        config.episodes = self.episodes;
        config.zenoh = peer.clone();
        Ok(Some(EpuckEmulator::start(config)?))
    }

    /// The simulator node on a thread of its own, with [`World::Simulator`].
    fn start_node(
        &mut self,
        robots: &[String],
        peer: &ZenohEndpoints,
        stop: &Arc<AtomicBool>,
    ) -> Result<RunningWorld, StackError> {
        if !matches!(self.world, World::Simulator) {
            return Ok(RunningWorld::None);
        }
        let mut config = SimNodeConfig::new(&self.swarm, self.task.clone(), peer.clone());
        config.robots = robots.to_vec();
        config.seed = self.seed;
        config.episodes = self.episodes;
        config.mode = if self.real_time {
            StepMode::RealTime
        } else {
            StepMode::LockStep {
                timeout: Duration::from_secs(2),
            }
        };
        for tune in std::mem::take(&mut self.tune_node) {
            tune(&mut config);
        }
        let stop = stop.clone();
        let handle = std::thread::Builder::new()
            .name("simulator node".into())
            .spawn(move || SimNode::run(config, &stop))
            .map_err(|source| StackError::Io {
                what: "starting the simulator node",
                source,
            })?;
        Ok(RunningWorld::Node(Some(handle)))
    }

    /// The adapter every robot of the team gets: the builder's, or the world's own.
    fn team_adapter(&self) -> Result<AdapterFactory, StackError> {
        if let Some(factory) = &self.adapter {
            return Ok(factory.clone());
        }
        let swarm = self.swarm.clone();
        match &self.world {
            World::Simulator => Ok(Arc::new(move |cx: &AdapterContext<'_>| {
                SimAdapter::with_express(cx.session, &swarm, &cx.config.robot, cx.config.express)
                    .map(|a| Box::new(a) as Box<dyn RobotAdapter>)
                    .map_err(|e| e.to_string())
            })),
            World::Emulator(_) => Ok(Arc::new(move |cx: &AdapterContext<'_>| {
                let address = cx
                    .emulator
                    .ok_or_else(|| "the emulator has no port for this robot".to_owned())?;
                EpuckAdapter::new(
                    cx.session,
                    &swarm,
                    &cx.config.robot,
                    &cx.config.task,
                    &EpuckConfig::new(&address.to_string()),
                )
                .map(|a| Box::new(a) as Box<dyn RobotAdapter>)
                .map_err(|e| e.to_string())
            })),
            World::None => Err(StackError::Config(
                "a stack without a world needs an adapter for its robots".into(),
            )),
        }
    }

    /// A robot's runtime configuration: the mode's deadlines, then the builder's changes.
    fn robot_config(&self, robot: &str, peer: &ZenohEndpoints) -> RuntimeConfig {
        let mut config = RuntimeConfig::new(&self.swarm, robot, self.task.clone(), peer.clone());
        if !self.real_time {
            // Lock-step: nothing else waits, and percepts come when the node steps, which
            // waits for every robot.
            config.action_deadline = Duration::from_secs(1);
            config.sense_timeout = Duration::from_secs(3);
        }
        if let Some(deadline) = self.action_deadline {
            config.action_deadline = deadline;
        }
        for tune in &self.tune_runtime {
            tune(&mut config);
        }
        config
    }

    /// Every robot the stack can start: the team, then the extra robots.
    fn launcher(
        &self,
        robots: &[String],
        peer: &ZenohEndpoints,
        emulator: Vec<SocketAddr>,
    ) -> Result<Launcher, StackError> {
        let team_adapter = self.team_adapter()?;
        let team = robots
            .iter()
            .enumerate()
            .map(|(index, robot)| (robot, index, team_adapter.clone()));
        let extra = self
            .extra_robots
            .iter()
            .enumerate()
            .map(|(k, (robot, factory))| (robot, robots.len() + k, factory.clone()));
        let members = team
            .chain(extra)
            .map(|(robot, index, factory)| {
                let member = Member {
                    config: self.robot_config(robot, peer),
                    index,
                    factory,
                };
                (robot.clone(), member)
            })
            .collect();
        Ok(Launcher {
            peer: peer.clone(),
            members,
            emulator,
            metrics: Arc::default(),
        })
    }

    /// Which robots share a session: the team by [`Sessions`], each extra robot alone.
    fn fleet_groups(&self, robots: &[String]) -> Vec<Vec<String>> {
        let shared = match self.sessions {
            Sessions::Auto => robots.len() > SESSION_PER_ROBOT_UP_TO,
            Sessions::PerRobot => false,
            Sessions::Shared => true,
        };
        let mut groups: Vec<Vec<String>> = if shared {
            vec![robots.to_vec()]
        } else {
            robots.iter().map(|r| vec![r.clone()]).collect()
        };
        groups.extend(self.extra_robots.iter().map(|(id, _)| vec![id.clone()]));
        groups
    }
}

/// A started policy server, its configuration (to restart it) and its repository.
type ServerParts = (
    Option<PolicyServer>,
    Option<ServerConfig>,
    Option<tempfile::TempDir>,
);

/// Uploads each bundle through the admin API, not activated.
fn upload_all(server: &PolicyServer, token: &str, dirs: &[PathBuf]) -> Result<(), StackError> {
    if dirs.is_empty() {
        return Ok(());
    }
    let base = format!("http://{}", server.admin_addr);
    let client = reqwest::blocking::Client::new();
    for dir in dirs {
        let failed = |why: String| StackError::Upload {
            dir: dir.display().to_string(),
            why,
        };
        let response =
            hcswarm_policy_server::client::upload_request(&client, &base, token, dir, false)
                .map_err(|e| failed(e.to_string()))?
                .send()
                .map_err(|e| failed(e.to_string()))?;
        if !response.status().is_success() {
            return Err(failed(response.text().unwrap_or_default()));
        }
    }
    Ok(())
}
