//! One robot's runtime: the control loop that closes the loop over Zenoh.
//!
//! Every tick: sense (through a [`RobotAdapter`]) -> encode (core's one encoder) -> publish
//! the [`ObservationMsg`] -> take the [`ActionMsg`] answering it within a deadline -> the
//! robot's own [`SafetyFilter`] -> wheel speeds out through the adapter -> status.
//!
//! It fails safe: no fresh sensing, no action in time (a dead or slow policy server), a lost
//! adapter link or a malformed message never drives the robot blind; the wheels get zero
//! speeds on that very tick and [`StatusMsg`] says why. It resumes by itself on the first
//! tick the cause is gone. Each stage's latency goes into an HDR histogram, summarised in
//! every status.
//!
//! ```no_run
//! use hcswarm_adapters::SimAdapter;
//! use hcswarm_runtime::{Runtime, RuntimeConfig};
//! use hcswarm_task::TaskConfig;
//! use hcswarm_transport::ZenohEndpoints;
//! use std::sync::atomic::AtomicBool;
//!
//! let task = TaskConfig::new(hcswarm_core::Task::Navigation, 3);
//! let zenoh = ZenohEndpoints::new(&[], &["tcp/127.0.0.1:7447".into()]);
//! let mut runtime = Runtime::connect(RuntimeConfig::new("lab", "robot-0", task, zenoh)).unwrap();
//! let mut robot = SimAdapter::new(runtime.session(), "lab", "robot-0").unwrap();
//! let report = runtime.run(&mut robot, &AtomicBool::new(false)).unwrap();
//! println!("{} ticks, {} stopped", report.ticks, report.stopped_ticks);
//! ```

mod fleet;
mod latency;
pub mod metrics;

pub use fleet::{FleetOutcome, parse_robot_ids, run_fleet};

pub use latency::{Latencies, SIGNIFICANT_FIGURES, Stage};
pub use metrics::RuntimeMetrics;

use hcswarm_adapters::{BodyKind, RobotAdapter, Sensed, Waker};
use hcswarm_core::{
    ActionMsg, NeighbourPercept, OBSERVATION_LAYOUT_VERSION, ObservationMsg, Obstacle, RobotMode,
    RobotTopic, StatusMsg, SwarmKeys, WIRE_VERSION, WheelSpeeds, WireError, WireMessage,
    encode_observation, observation_size,
};
use hcswarm_safety::{Arena, NeighbourState, SafetyConfig, SafetyFilter, SafetyInput};
use hcswarm_task::{TaskConfig, navigation_obstacles, safety_config};
use hcswarm_transport::{ZenohEndpoints, now_ns, open_session};
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::pubsub::{Publisher, Subscriber};

/// Everything one runtime runs with. [`RuntimeConfig::new`] gives the defaults.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RuntimeConfig {
    /// Swarm name, the second chunk of every key.
    pub swarm: String,
    /// This robot's id.
    pub robot: String,
    /// The task: the encoder's scales, the arena and obstacles the filter keeps clear of.
    pub task: TaskConfig,
    /// How long to wait for the action answering an observation before stopping the robot
    /// for the tick. By default half the task's control period (50 ms at 10 Hz).
    pub action_deadline: Duration,
    /// No percept for this long stops the robot. By default three control periods.
    pub sense_timeout: Duration,
    /// The robot's safety filter. By default the filter's defaults for the task's robots.
    pub safety: SafetyConfig,
    /// Status is published this often (and on every change of mode). By default 1 s.
    pub status_period: Duration,
    /// How long [`Runtime::connect`] waits for a policy server to listen. By default 30 s.
    pub policy_timeout: Duration,
    /// Serve Prometheus metrics on `http://<this>/metrics` (port 0: any free port). By
    /// default none.
    #[serde(default)]
    pub metrics_addr: Option<SocketAddr>,
    /// A lost track (a body whose pose is older than the adapter's pose timeout) is kept
    /// clear of with a margin that grows at the top speed for this long, then holds: the
    /// region stays to be avoided until the body is tracked again. By default 2 s.
    #[serde(default = "default_lost_track_limit")]
    pub lost_track_limit: Duration,
    /// Observations go out express (each a batch of its own, out at once). By default on;
    /// [`run_fleet`] turns it off for more than [`hcswarm_transport::EXPRESS_UP_TO_ROBOTS`]
    /// robots on one session, where batching their messages is cheaper and faster.
    #[serde(default = "default_express")]
    pub express: bool,
    pub zenoh: ZenohEndpoints,
}

fn default_express() -> bool {
    true
}

impl RuntimeConfig {
    /// The defaults for robot `robot` of `swarm` on `task`.
    pub fn new(swarm: &str, robot: &str, task: TaskConfig, zenoh: ZenohEndpoints) -> Self {
        let period = Duration::from_secs_f32(task.control_period_s);
        Self {
            swarm: swarm.to_owned(),
            robot: robot.to_owned(),
            action_deadline: period / 2,
            sense_timeout: period * 3,
            safety: safety_config(&task),
            status_period: Duration::from_secs(1),
            policy_timeout: Duration::from_secs(30),
            metrics_addr: None,
            lost_track_limit: default_lost_track_limit(),
            express: true,
            task,
            zenoh,
        }
    }
}

fn default_lost_track_limit() -> Duration {
    Duration::from_secs(2)
}

/// Why the runtime could not start or go on.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    /// The task cannot make a world.
    #[error(transparent)]
    Task(#[from] hcswarm_task::TaskError),
    /// The safety filter's configuration makes no filter.
    #[error(transparent)]
    Safety(#[from] hcswarm_safety::InvalidSafetyConfig),
    /// The swarm or robot name is no key chunk.
    #[error("invalid runtime configuration: {0}")]
    Name(#[from] hcswarm_core::InvalidChunk),
    /// The metrics server cannot listen where asked.
    #[error("serving metrics on {addr}: {source}")]
    Metrics {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    /// Zenoh refused the session, a declaration or a publication.
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("no policy server listens for {robot}'s observations after {waited:?}")]
    NoPolicyServer { robot: String, waited: Duration },
}

/// What a run did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RuntimeReport {
    /// Ticks run (percepts acted on).
    pub ticks: u64,
    /// Ticks on which the robot was stopped, by this runtime's choice.
    pub stopped_ticks: u64,
    /// Times the robot was held stopped without a tick: no fresh percept, or the adapter's
    /// link was down.
    pub sense_failures: u64,
    /// Ticks on which the filter changed the policy's command.
    pub interventions: u64,
    /// Actions that came after their deadline, for an earlier tick.
    pub late_actions: u64,
    /// Messages dropped as malformed or of another wire version (actions and percepts).
    pub dropped: u64,
    /// Percepts refused whole (a NaN, infinite or non-unit-rotation component): the robot
    /// stopped that tick.
    pub refused_percepts: u64,
    /// Actions refused whole (a NaN or infinite component): the robot stopped that tick.
    pub refused_actions: u64,
}

/// A tick between its observation going out and its action coming in.
#[derive(Debug)]
struct Begun {
    started: Instant,
    published: Instant,
    /// Why the observation did not go out: the tick stops the robot without waiting.
    unpublished: Option<String>,
}

/// Where a polled control loop is.
enum Phase {
    /// Waiting for a percept.
    Sensing,
    /// The observation is out; waiting for its action until the deadline.
    Awaiting { sensed: Box<Sensed>, begun: Begun },
}

/// A control loop stepped by [`Runtime::poll`].
pub(crate) struct Polled {
    lp: LoopState,
    phase: Phase,
    last_sensed: Instant,
    /// After an adapter error: not before this.
    retry_at: Option<Instant>,
}

impl Polled {
    pub(crate) fn new(config: &RuntimeConfig) -> Self {
        Self {
            lp: LoopState::new(config),
            phase: Phase::Sensing,
            last_sensed: Instant::now(),
            retry_at: None,
        }
    }
}

/// What the control loop carries from tick to tick.
struct LoopState {
    reason: Option<String>,
    last_status: Option<Instant>,
    obs: Vec<f32>,
}

impl LoopState {
    fn new(config: &RuntimeConfig) -> Self {
        Self {
            reason: None,
            last_status: None,
            obs: vec![0.0; observation_size(config.task.task)],
        }
    }
}

/// A robot's runtime, connected to its swarm.
pub struct Runtime {
    config: RuntimeConfig,
    session: zenoh::Session,
    observations: Publisher<'static>,
    status: Publisher<'static>,
    actions: mpsc::Receiver<ActionMsg>,
    dropped_actions: Arc<AtomicU64>,
    filter: SafetyFilter,
    obstacles: Vec<Obstacle>,
    latencies: Latencies,
    metrics: Arc<RuntimeMetrics>,
    metrics_addr: Option<SocketAddr>,
    reported_dropped: u64,
    report: RuntimeReport,
    /// Called when an action arrives (a fleet's shared worker), once set.
    waker: Arc<std::sync::OnceLock<Waker>>,
    _action_subscriber: Subscriber<()>,
    // Dropping it stops the metrics server.
    _metrics_shutdown: Option<tokio::sync::oneshot::Sender<()>>,
}

impl Runtime {
    /// Opens the Zenoh session, declares the robot's keys and waits until a policy server
    /// listens for its observations.
    pub fn connect(config: RuntimeConfig) -> Result<Self, RuntimeError> {
        let session =
            open_session(&config.zenoh).map_err(|e| RuntimeError::Zenoh(e.to_string()))?;
        Self::on_session(session, config)
    }

    /// As [`Runtime::connect`], on a session the process already has (`config.zenoh` is not
    /// read): many robots' runtimes share one session in [`run_fleet`].
    pub fn on_session(
        session: zenoh::Session,
        config: RuntimeConfig,
    ) -> Result<Self, RuntimeError> {
        config.safety.validate()?;
        config.task.validate()?;
        let keys = SwarmKeys::new(&config.swarm)?;
        let key = |topic| keys.robot(&config.robot, topic).map_err(RuntimeError::from);
        let zenoh = |e: zenoh::Error| RuntimeError::Zenoh(e.to_string());
        // Never wait on a slow peer: a congested observation is dropped and the tick stops
        // the robot by its deadline, as a lost one would.
        let observations = session
            .declare_publisher(key(RobotTopic::Obs)?)
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .express(config.express)
            .wait()
            .map_err(zenoh)?;
        let status = session
            .declare_publisher(key(RobotTopic::Status)?)
            .wait()
            .map_err(zenoh)?;
        let (tx, actions) = mpsc::channel();
        let dropped_actions = Arc::new(AtomicU64::new(0));
        let counter = dropped_actions.clone();
        let robot = config.robot.clone();
        let waker = Arc::new(std::sync::OnceLock::<Waker>::new());
        let wake = waker.clone();
        let action_subscriber = session
            .declare_subscriber(key(RobotTopic::Action)?)
            .callback(
                move |sample| match ActionMsg::from_bytes(&sample.payload().to_bytes()) {
                    Ok(msg) if msg.robot == robot => {
                        let _ = tx.send(msg);
                        if let Some(wake) = wake.get() {
                            wake();
                        }
                    }
                    Ok(_) | Err(WireError::Malformed { .. }) | Err(WireError::Version { .. }) => {
                        counter.fetch_add(1, Ordering::Relaxed);
                    }
                },
            )
            .wait()
            .map_err(zenoh)?;
        let waited = Instant::now();
        while !observations
            .matching_status()
            .wait()
            .map_err(zenoh)?
            .matching()
        {
            if waited.elapsed() >= config.policy_timeout {
                return Err(RuntimeError::NoPolicyServer {
                    robot: config.robot.clone(),
                    waited: config.policy_timeout,
                });
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let metrics = Arc::new(RuntimeMetrics::new(&config.robot));
        let (metrics_addr, metrics_shutdown) = match config.metrics_addr {
            Some(addr) => {
                let (bound, shutdown) = metrics::serve(metrics.clone(), addr)
                    .map_err(|source| RuntimeError::Metrics { addr, source })?;
                (Some(bound), Some(shutdown))
            }
            None => (None, None),
        };
        let obstacles = match config.task.task {
            hcswarm_core::Task::Navigation => {
                navigation_obstacles(config.task.arena_half_extent_m).to_vec()
            }
            _ => Vec::new(),
        };
        Ok(Self {
            filter: SafetyFilter::new(config.safety.clone()),
            obstacles,
            config,
            session,
            observations,
            status,
            actions,
            dropped_actions,
            latencies: Latencies::new(),
            metrics,
            metrics_addr,
            reported_dropped: 0,
            report: RuntimeReport::default(),
            waker,
            _action_subscriber: action_subscriber,
            _metrics_shutdown: metrics_shutdown,
        })
    }

    /// The Zenoh session, for adapters that talk over it.
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// What it runs with.
    pub fn config(&self) -> &RuntimeConfig {
        &self.config
    }

    /// Where the Prometheus metrics are served, when they are.
    pub fn metrics_addr(&self) -> Option<SocketAddr> {
        self.metrics_addr
    }

    /// Records a stage's latency in the histograms of the status and of the metrics.
    fn record(&mut self, stage: Stage, ns: u64) {
        self.latencies.record_ns(stage, ns);
        self.metrics.observe(stage, ns);
    }

    /// The latency histograms so far.
    pub fn latencies(&self) -> &Latencies {
        &self.latencies
    }

    /// Runs the control loop until `stop` is set.
    pub fn run(
        &mut self,
        robot: &mut dyn RobotAdapter,
        stop: &AtomicBool,
    ) -> Result<RuntimeReport, RuntimeError> {
        let mut lp = LoopState::new(&self.config);
        while !stop.load(Ordering::Relaxed) {
            let sensed = robot.sense(self.config.sense_timeout);
            if stop.load(Ordering::Relaxed) {
                break;
            }
            let cause = match sensed {
                Ok(Some(sensed)) => match self.begin_tick(robot, &sensed, &mut lp.obs) {
                    Ok(begun) => {
                        let action = match begun.unpublished {
                            None => self.await_action(
                                &sensed,
                                begun.published + self.config.action_deadline,
                            ),
                            Some(_) => None,
                        };
                        self.finish_tick(robot, &sensed, begun, action)
                    }
                    Err(cause) => Some(cause),
                },
                Ok(None) => self.sense_failed(robot, None),
                Err(e) => self.sense_failed(robot, Some(e)),
            };
            if matches!(cause.as_deref(), Some(c) if c.starts_with("adapter")) {
                // A lost link: do not spin while the adapter reconnects.
                std::thread::sleep(self.config.sense_timeout / 3);
            }
            self.after_tick(robot, &mut lp, cause);
        }
        Ok(self.shut_down(robot))
    }

    /// Stops the robot and publishes the last status; the whole run's report (also how a
    /// fleet's worker ends a polled loop).
    pub(crate) fn shut_down(&mut self, robot: &mut dyn RobotAdapter) -> RuntimeReport {
        robot.stop();
        // A last status with the whole run's figures, for whoever watches.
        self.publish_status(
            &Some("stopped: the runtime is shutting down".into()),
            robot.dropped(),
        );
        self.report.dropped = self.dropped_actions.load(Ordering::Relaxed) + robot.dropped();
        self.report.clone()
    }

    /// No fresh percept (`None`) or a failed adapter: the robot stops; the reason.
    fn sense_failed(
        &mut self,
        robot: &mut dyn RobotAdapter,
        error: Option<hcswarm_adapters::AdapterError>,
    ) -> Option<String> {
        self.report.sense_failures += 1;
        self.metrics.sense_failures.inc();
        robot.stop();
        Some(match error {
            Some(e) => format!("adapter: {e}"),
            None => "no fresh sensing".to_owned(),
        })
    }

    /// After each tick or sensing failure: the log on a change of mode, the metrics, and
    /// the status when due.
    fn after_tick(
        &mut self,
        robot: &mut dyn RobotAdapter,
        lp: &mut LoopState,
        cause: Option<String>,
    ) {
        let changed = cause != lp.reason;
        if changed {
            match &cause {
                Some(c) => tracing::warn!(robot = %self.config.robot, "stopped: {c}"),
                None => tracing::info!(robot = %self.config.robot, "running"),
            }
        }
        lp.reason = cause;
        self.metrics.stopped.set(i64::from(lp.reason.is_some()));
        let dropped = self.dropped_actions.load(Ordering::Relaxed) + robot.dropped();
        self.metrics
            .dropped
            .inc_by(dropped.saturating_sub(self.reported_dropped));
        self.reported_dropped = dropped;
        if changed
            || lp
                .last_status
                .is_none_or(|t| t.elapsed() >= self.config.status_period)
        {
            self.publish_status(&lp.reason, robot.dropped());
            lp.last_status = Some(Instant::now());
        }
    }

    /// The first half of a tick on a fresh percept: the observation encoded and published
    /// (or why it could not go out). `Err` with the reason the robot stops when the percept
    /// is refused.
    fn begin_tick(
        &mut self,
        robot: &mut dyn RobotAdapter,
        sensed: &Sensed,
        obs: &mut [f32],
    ) -> Result<Begun, String> {
        let started = Instant::now();
        self.report.ticks += 1;
        self.metrics.ticks.inc();
        self.record(Stage::Sense, now_ns().saturating_sub(sensed.stamp_ns));
        let stop = |this: &mut Self, robot: &mut dyn RobotAdapter, cause: String| {
            robot.stop();
            this.report.stopped_ticks += 1;
            this.metrics.stopped_ticks.inc();
            Err(cause)
        };
        if let Some(part) = sensed.percept.invalid_part() {
            // Refused whole: nothing of it reaches the policy or the filter.
            self.report.refused_percepts += 1;
            self.metrics.refused_percepts.inc();
            return stop(
                self,
                robot,
                format!("refused percept: {part} is not a valid number"),
            );
        }
        let task = &self.config.task;
        encode_observation(task.task, &task.encoder(), &sensed.percept, obs)
            .expect("buffer sized from the layout");
        let msg = ObservationMsg {
            wire: WIRE_VERSION,
            robot: self.config.robot.clone(),
            episode: sensed.episode,
            seq: sensed.seq,
            stamp_ns: now_ns(),
            task: task.task,
            layout: OBSERVATION_LAYOUT_VERSION,
            obs: obs.to_vec(),
        };
        let published = Instant::now();
        let unpublished = self
            .observations
            .put(msg.to_bytes())
            .wait()
            .err()
            .map(|e| format!("cannot publish the observation: {e}"));
        Ok(Begun {
            started,
            published,
            unpublished,
        })
    }

    /// The second half of a tick: the action (or none by the deadline) through the filter to
    /// the wheels; the reason the robot is stopped, if it is.
    fn finish_tick(
        &mut self,
        robot: &mut dyn RobotAdapter,
        sensed: &Sensed,
        begun: Begun,
        action: Option<ActionMsg>,
    ) -> Option<String> {
        let mut cause = begun.unpublished;
        let action = match action {
            Some(a) if !a.action.iter().all(|v| v.is_finite()) => {
                self.report.refused_actions += 1;
                self.metrics.refused_actions.inc();
                cause = Some("refused action: not a finite number".to_owned());
                None
            }
            other => other,
        };
        let wheels = match action {
            Some(action) => {
                self.record(Stage::Policy, begun.published.elapsed().as_nanos() as u64);
                let filtered = Instant::now();
                let wheels = self.filtered_wheels(sensed, action.action);
                self.record(Stage::Filter, filtered.elapsed().as_nanos() as u64);
                wheels
            }
            None => {
                cause.get_or_insert_with(|| {
                    format!(
                        "no action within {} ms",
                        self.config.action_deadline.as_millis()
                    )
                });
                WheelSpeeds::STOP
            }
        };
        let actuated = Instant::now();
        if let Err(e) = robot.actuate(sensed, wheels) {
            robot.stop();
            cause = Some(format!("adapter: {e}"));
        }
        self.record(Stage::Actuate, actuated.elapsed().as_nanos() as u64);
        self.record(Stage::Loop, begun.started.elapsed().as_nanos() as u64);
        self.record(Stage::Total, now_ns().saturating_sub(sensed.stamp_ns));
        if cause.is_some() {
            self.report.stopped_ticks += 1;
            self.metrics.stopped_ticks.inc();
        }
        cause
    }

    /// Has `waker` called whenever an action for this robot arrives (set once).
    pub(crate) fn set_waker(&self, waker: Waker) {
        let _ = self.waker.set(waker);
    }

    /// Steps the control loop as far as it can go without blocking: the same ticks, deadlines,
    /// fail-safe and statuses as [`Runtime::run`], for a worker that steps many robots. Returns
    /// when it must be stepped again if nothing wakes it sooner.
    pub(crate) fn poll(&mut self, robot: &mut dyn RobotAdapter, p: &mut Polled) -> Instant {
        let now = Instant::now();
        loop {
            match std::mem::replace(&mut p.phase, Phase::Sensing) {
                Phase::Awaiting { sensed, begun } => {
                    let deadline = begun.published + self.config.action_deadline;
                    let action = self.poll_action(&sensed);
                    if action.is_none() && now < deadline {
                        p.phase = Phase::Awaiting { sensed, begun };
                        return deadline;
                    }
                    let cause = self.finish_tick(robot, &sensed, begun, action);
                    self.after_tick(robot, &mut p.lp, cause);
                }
                Phase::Sensing => {
                    if let Some(at) = p.retry_at.filter(|&at| now < at) {
                        return at;
                    }
                    p.retry_at = None;
                    match robot.sense(Duration::ZERO) {
                        Ok(Some(sensed)) => {
                            p.last_sensed = now;
                            match self.begin_tick(robot, &sensed, &mut p.lp.obs) {
                                Ok(begun) if begun.unpublished.is_none() => {
                                    p.phase = Phase::Awaiting {
                                        sensed: Box::new(sensed),
                                        begun,
                                    };
                                }
                                Ok(begun) => {
                                    let cause = self.finish_tick(robot, &sensed, begun, None);
                                    self.after_tick(robot, &mut p.lp, cause);
                                }
                                Err(cause) => self.after_tick(robot, &mut p.lp, Some(cause)),
                            }
                        }
                        Ok(None) => {
                            let due = p.last_sensed + self.config.sense_timeout;
                            if now < due {
                                return due;
                            }
                            let cause = self.sense_failed(robot, None);
                            self.after_tick(robot, &mut p.lp, cause);
                            p.last_sensed = now;
                            return now + self.config.sense_timeout;
                        }
                        Err(e) => {
                            let cause = self.sense_failed(robot, Some(e));
                            self.after_tick(robot, &mut p.lp, cause);
                            // A lost link: do not spin while the adapter reconnects.
                            let at = now + self.config.sense_timeout / 3;
                            p.retry_at = Some(at);
                            return at;
                        }
                    }
                }
            }
        }
    }

    /// The action answering `sensed` if it has come; answers to earlier ticks are discarded
    /// and counted.
    fn poll_action(&mut self, sensed: &Sensed) -> Option<ActionMsg> {
        while let Ok(msg) = self.actions.try_recv() {
            if msg.episode == sensed.episode && msg.seq == sensed.seq {
                return Some(msg);
            }
            self.report.late_actions += 1;
            self.metrics.late_actions.inc();
        }
        None
    }

    /// The action answering `sensed`, waiting until `deadline`; answers to earlier ticks are
    /// discarded and counted.
    fn await_action(&mut self, sensed: &Sensed, deadline: Instant) -> Option<ActionMsg> {
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let msg = if left.is_zero() {
                self.actions.try_recv().ok()?
            } else {
                self.actions.recv_timeout(left).ok()?
            };
            if msg.episode == sensed.episode && msg.seq == sensed.seq {
                return Some(msg);
            }
            self.report.late_actions += 1;
            self.metrics.late_actions.inc();
        }
    }

    /// The filter's wheel speeds for the policy's `action` on `sensed`.
    fn filtered_wheels(&mut self, sensed: &Sensed, action: [f32; 2]) -> WheelSpeeds {
        let p = &sensed.percept;
        let c = &self.config.task;
        let top_speed = c.calibration.top_speed();
        // Finite by now (refused otherwise); the action box is [-1, 1] per component.
        let body = hcswarm_core::Vec2::new(action[0].clamp(-1.0, 1.0), action[1].clamp(-1.0, 1.0))
            * top_speed;
        let neighbours = self.keep_clear_of(sensed);
        let out = self.filter.filter(&SafetyInput {
            pose: p.pose,
            nominal: p.pose.transform_vector(&body),
            neighbours: &neighbours,
            obstacles: &self.obstacles,
            arena: Some(Arena::square(c.arena_half_extent_m)),
            pose_age_margin_m: self.config.safety.max_speed * sensed.pose_age.as_secs_f32(),
        });
        self.report.interventions += out.intervened as u64;
        self.metrics.interventions.inc_by(out.intervened as u64);
        // The filtered velocity as a policy action, then that action's wheel speeds: the
        // path the simulator takes for an action, so a robot runs bit for bit what
        // `hcswarm eval --safety` evaluated (a direct velocity-to-wheels conversion differs in
        // the last bit, and a crowd of robots amplifies that into another episode).
        c.calibration
            .action_to_wheels(out.action(&p.pose, top_speed), c.projection_distance_m)
    }

    /// The bodies the filter keeps clear of. Every pose is as old as the adapter says, and
    /// each body may have moved at the top speed since: the pair's distance widens by
    /// `max_speed * (own age + its age)`. Fresh teammates share the constraint; a lost track
    /// (its age capped at `lost_track_limit`) and a stranger leave it all to this robot.
    fn keep_clear_of(&self, sensed: &Sensed) -> Vec<NeighbourState> {
        let v = self.config.safety.max_speed;
        let own = sensed.pose_age.as_secs_f32();
        let limit = self.config.lost_track_limit.as_secs_f32();
        match &sensed.bodies {
            None => sensed
                .percept
                .neighbours
                .iter()
                .map(|n: &NeighbourPercept| {
                    NeighbourState::cooperative(n.pose).with_extra_distance(v * own)
                })
                .collect(),
            Some(bodies) => bodies
                .iter()
                .map(|b| {
                    let age = b.age.as_secs_f32().min(limit);
                    let state = match b.kind {
                        BodyKind::Teammate => NeighbourState::cooperative(b.pose),
                        BodyKind::Stranger => {
                            NeighbourState::non_cooperative(b.pose, Some(b.velocity))
                        }
                        BodyKind::Lost => NeighbourState::non_cooperative(b.pose, None),
                    };
                    state.with_extra_distance(v * (own + age))
                })
                .collect(),
        }
    }

    fn publish_status(&self, reason: &Option<String>, adapter_dropped: u64) {
        let msg = StatusMsg {
            wire: WIRE_VERSION,
            robot: self.config.robot.clone(),
            stamp_ns: now_ns(),
            mode: if reason.is_some() {
                RobotMode::Stopped
            } else {
                RobotMode::Running
            },
            reason: reason.clone(),
            ticks: self.report.ticks,
            interventions: self.report.interventions,
            dropped: self.dropped_actions.load(Ordering::Relaxed) + adapter_dropped,
            stopped_ticks: self.report.stopped_ticks,
            latency: self.latencies.summary(),
        };
        if let Err(e) = self.status.put(msg.to_bytes()).wait() {
            tracing::warn!("publishing the status failed: {e}");
        }
    }
}
