//! The bundled simulator as a Zenoh node: what each robot senses goes out, wheel commands
//! come in, the world advances.
//!
//! Per tick t of episode e the node publishes every robot's [`PerceptMsg`] (`seq = t`) on
//! `hcswarm/<swarm>/robot/<id>/percept`, collects the [`WheelCommandMsg`]s answering it on
//! `.../wheels`, steps the world and publishes the ground truth ([`SimStateMsg`],
//! `hcswarm/<swarm>/sim/state`); an episode's end goes out as an [`EpisodeMsg`]
//! (`hcswarm/<swarm>/sim/episode`), and the static world ([`SceneMsg`],
//! `hcswarm/<swarm>/sim/scene`) on each episode's first tick and every ten ticks after.
//!
//! - [`StepMode::LockStep`]: tick t advances once every robot's command for t arrived, or
//!   after a timeout (counted: the late robots hold still for that tick, and the state says
//!   which). Deterministic for a seed, and as fast as the loop allows.
//! - [`StepMode::RealTime`]: one tick per control period on the wall clock, with whatever
//!   commands arrived.
//!
//! Before the first tick the node waits until every robot's percept key has a subscriber
//! (its runtime is listening), so no percept is sent into the void.

use crate::NodeError;
use hcswarm_core::{
    EpisodeMsg, PerceptMsg, RobotTopic, SCENE_PERIOD_TICKS, SceneMsg, SimStateMsg, SwarmKeys,
    WIRE_VERSION, WheelCommandMsg, WheelSpeeds, WireMessage,
};
use hcswarm_sim::{Env, StepOutcome};
use hcswarm_task::{Scene, TaskConfig, default_robot_ids};
use hcswarm_transport::{ZenohEndpoints, now_ns, open_session};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// How the node advances time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum StepMode {
    /// Wait for every robot's command, at most `timeout` per tick.
    LockStep { timeout: Duration },
    /// One tick per control period of the task.
    RealTime,
}

/// Everything a simulator node runs with.
#[derive(Clone, Debug)]
pub struct SimNodeConfig {
    /// Swarm name, the second chunk of every key.
    pub swarm: String,
    pub task: TaskConfig,
    /// Seed of the episodes (episode k starts the same for every policy).
    pub seed: u64,
    /// Robot ids, one per robot of the task. By default `robot-0`, `robot-1`, ...
    pub robots: Vec<String>,
    pub mode: StepMode,
    /// Stop after this many episodes (`None`: run until stopped).
    pub episodes: Option<u64>,
    /// How long to wait for every runtime to be listening before the first tick.
    pub ready_timeout: Duration,
    pub zenoh: ZenohEndpoints,
}

impl SimNodeConfig {
    /// Defaults for `task`: robots `robot-0..`, lock-step with a 1 s timeout, 30 s to get ready.
    pub fn new(swarm: &str, task: TaskConfig, zenoh: ZenohEndpoints) -> Self {
        Self {
            swarm: swarm.to_owned(),
            robots: default_robot_ids(task.n_agents),
            task,
            seed: 1,
            mode: StepMode::LockStep {
                timeout: Duration::from_secs(1),
            },
            episodes: Some(1),
            ready_timeout: Duration::from_secs(30),
            zenoh,
        }
    }
}

/// What a node run did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SimNodeReport {
    /// Every finished episode.
    pub episodes: Vec<EpisodeMsg>,
    /// Ticks on which some robot's command was late (lock-step) or missing (real time).
    pub late_ticks: u64,
    /// Wheel commands dropped as malformed, of another wire version, or for another tick.
    pub dropped: u64,
}

/// The simulator node.
pub struct SimNode;

impl SimNode {
    /// Runs episodes until `config.episodes` are done or `stop` is set. Blocking: run it on
    /// a thread of its own.
    pub fn run(config: SimNodeConfig, stop: &AtomicBool) -> Result<SimNodeReport, NodeError> {
        let n = config.task.n_agents;
        if config.robots.len() != n {
            return Err(NodeError::Team(format!(
                "{} robot ids for a team of {n}",
                config.robots.len()
            )));
        }
        let keys = SwarmKeys::new(&config.swarm)?;
        let zenoh = |e: zenoh::Error| NodeError::Zenoh(e.to_string());
        let session = open_session(&config.zenoh).map_err(zenoh)?;
        for endpoint in hcswarm_transport::loopback::bound_endpoints(&session) {
            tracing::info!("zenoh listening on {endpoint}");
        }
        let mut env = Env::new(config.task.clone(), config.seed).map_err(NodeError::from)?;

        let dropped = Arc::new(AtomicU64::new(0));
        let (tx, rx) = mpsc::channel::<WheelCommandMsg>();
        let counter = dropped.clone();
        // Every robot's wheel key declared here: Zenoh then keeps each key's route instead of
        // matching every command against every key it knows (a cost that grew with the team).
        let _routes: Vec<zenoh::key_expr::KeyExpr<'static>> = config
            .robots
            .iter()
            .map(|id| {
                let key = keys
                    .robot(id, RobotTopic::Wheels)
                    .map_err(NodeError::from)?;
                session.declare_keyexpr(key).wait().map_err(zenoh)
            })
            .collect::<Result<_, _>>()?;
        let _wheels = session
            .declare_subscriber(keys.all_robots(RobotTopic::Wheels))
            .callback(move |sample| {
                match WheelCommandMsg::from_bytes(&sample.payload().to_bytes()) {
                    Ok(msg) => {
                        let _ = tx.send(msg);
                    }
                    Err(_) => {
                        counter.fetch_add(1, Ordering::Relaxed);
                    }
                }
            })
            .wait()
            .map_err(zenoh)?;
        let mut percepts = Vec::with_capacity(n);
        for id in &config.robots {
            let key = keys
                .robot(id, RobotTopic::Percept)
                .map_err(NodeError::from)?;
            percepts.push(
                session
                    .declare_publisher(key)
                    .congestion_control(zenoh::qos::CongestionControl::Block)
                    .express(hcswarm_transport::express_for(n))
                    .wait()
                    .map_err(zenoh)?,
            );
        }
        let truth = TruthPublisher::new(&keys, &config.robots, &config.task, config.seed)?;

        // Every runtime must be listening before the first percept goes out.
        let ready_deadline = Instant::now() + config.ready_timeout;
        loop {
            if stop.load(Ordering::Relaxed) {
                return Ok(SimNodeReport::default());
            }
            let mut missing = Vec::new();
            for (publisher, id) in percepts.iter().zip(&config.robots) {
                if !publisher
                    .matching_status()
                    .wait()
                    .map_err(zenoh)?
                    .matching()
                {
                    missing.push(id.as_str());
                }
            }
            if missing.is_empty() {
                break;
            }
            if Instant::now() >= ready_deadline {
                return Err(NodeError::NotReady(format!(
                    "no runtime listens for robots {missing:?} after {:?}",
                    config.ready_timeout
                )));
            }
            std::thread::sleep(Duration::from_millis(20));
        }

        let index_of = |robot: &str| config.robots.iter().position(|r| r == robot);
        let period = Duration::from_secs_f32(config.task.control_period_s);
        let mut report = SimNodeReport::default();
        let mut episode = 0u64;
        let mut late_in_episode = 0u32;
        let mut wheels = vec![WheelSpeeds::STOP; n];
        let mut got = vec![false; n];
        let mut percept = hcswarm_core::Percept::default();
        let mut next_tick = Instant::now();
        loop {
            if stop.load(Ordering::Relaxed) {
                break;
            }
            let tick = env.episode_step() as u64;
            let stamp = now_ns();
            for (i, publisher) in percepts.iter().enumerate() {
                env.percept_into(i, &mut percept);
                let msg = PerceptMsg {
                    wire: WIRE_VERSION,
                    robot: config.robots[i].clone(),
                    episode,
                    seq: tick,
                    stamp_ns: stamp,
                    percept: percept.clone(),
                };
                publisher.put(msg.to_bytes()).wait().map_err(zenoh)?;
            }
            got.fill(false);
            wheels.fill(WheelSpeeds::STOP);
            let deadline = match config.mode {
                StepMode::LockStep { timeout } => Instant::now() + timeout,
                StepMode::RealTime => {
                    next_tick += period;
                    next_tick
                }
            };
            while got.iter().any(|g| !g) {
                let left = deadline.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    break;
                }
                match rx.recv_timeout(left) {
                    Ok(msg) => match index_of(&msg.robot) {
                        Some(i) if msg.episode == episode && msg.seq == tick => {
                            wheels[i] = msg.wheels;
                            got[i] = true;
                        }
                        // Late answers to an earlier tick, or robots of another team.
                        _ => report.dropped += 1,
                    },
                    Err(mpsc::RecvTimeoutError::Timeout) => break,
                    Err(mpsc::RecvTimeoutError::Disconnected) => {
                        return Err(NodeError::Zenoh("the session closed".into()));
                    }
                }
            }
            if config.mode == StepMode::RealTime {
                // Commands that came early for this tick are used; the tick waits its period.
                std::thread::sleep(deadline.saturating_duration_since(Instant::now()));
            }
            let late: Vec<String> = got
                .iter()
                .zip(&config.robots)
                .filter(|(g, _)| !**g)
                .map(|(_, r)| r.clone())
                .collect();
            if !late.is_empty() {
                report.late_ticks += 1;
                late_in_episode += 1;
            }
            let outcome = env.step_wheels(&wheels);
            if let Some(end) =
                truth.publish(&session, &env, &outcome, episode, late, late_in_episode)?
            {
                report.episodes.push(end);
                episode += 1;
                late_in_episode = 0;
                env.reset();
                if config.episodes.is_some_and(|e| episode >= e) {
                    break;
                }
            }
        }
        report.dropped += dropped.load(Ordering::Relaxed);
        Ok(report)
    }
}

/// Publishes the ground truth after every tick (`.../sim/state`) and the end of every
/// episode (`.../sim/episode`): the simulator node's and the E-puck2 emulator's.
pub(crate) struct TruthPublisher {
    state_key: String,
    episode_key: String,
    scene_key: String,
    robots: Vec<String>,
    /// The scene of every episode; each gets its episode, stamp and target.
    scene: SceneMsg,
}

impl TruthPublisher {
    pub(crate) fn new(
        keys: &SwarmKeys,
        robots: &[String],
        config: &TaskConfig,
        seed: u64,
    ) -> Result<Self, NodeError> {
        let key = |name| keys.sim(name).map_err(NodeError::from);
        Ok(Self {
            state_key: key("state")?,
            episode_key: key("episode")?,
            scene_key: key("scene")?,
            robots: robots.to_vec(),
            scene: SceneMsg {
                seed,
                ..Scene::for_task(config, None).message(config, robots.to_vec())
            },
        })
    }

    /// The static part of `env`'s world in episode `episode`.
    fn scene(&self, env: &Env, episode: u64) -> SceneMsg {
        SceneMsg {
            episode,
            stamp_ns: now_ns(),
            target: env.target(),
            ..self.scene.clone()
        }
    }

    /// Publishes the state `env` is in after `outcome`, and the episode's end if it ended
    /// (returned). `late_robots` held still this tick; `late_ticks` so far in the episode.
    pub(crate) fn publish(
        &self,
        session: &zenoh::Session,
        env: &Env,
        outcome: &StepOutcome,
        episode: u64,
        late_robots: Vec<String>,
        late_ticks: u32,
    ) -> Result<Option<EpisodeMsg>, NodeError> {
        let zenoh = |e: zenoh::Error| NodeError::Zenoh(e.to_string());
        if outcome.episode_step % SCENE_PERIOD_TICKS == 1 {
            session
                .put(&self.scene_key, self.scene(env, episode).to_bytes())
                .wait()
                .map_err(zenoh)?;
        }
        let state = SimStateMsg {
            wire: WIRE_VERSION,
            episode,
            step: outcome.episode_step,
            stamp_ns: now_ns(),
            robots: self.robots.clone(),
            poses: env.world().robots.iter().map(|r| r.pose).collect(),
            prey: env.prey().map(|p| p.position),
            target: env.target(),
            robot_contacts: outcome.contacts.robot_robot,
            obstacle_contacts: outcome.contacts.robot_obstacle,
            late_robots,
        };
        session
            .put(&self.state_key, state.to_bytes())
            .wait()
            .map_err(zenoh)?;
        if !(outcome.terminated || outcome.truncated) {
            return Ok(None);
        }
        let end = EpisodeMsg {
            wire: WIRE_VERSION,
            episode,
            steps: outcome.episode_step,
            success: outcome.terminated,
            collisions: env.episode_collisions(),
            late_ticks,
        };
        session
            .put(&self.episode_key, end.to_bytes())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .wait()
            .map_err(zenoh)?;
        tracing::info!(
            episode,
            steps = end.steps,
            success = end.success,
            collisions = end.collisions,
            "episode finished"
        );
        Ok(Some(end))
    }
}
