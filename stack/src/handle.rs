//! [`Stack`]: a running swarm, its endpoints and reports, the faults tests inject, and the
//! shutdown that stops the wheels first.

use crate::fleet::{Fleet, Launcher};
use crate::tap::{Tap, TapState};
use crate::{StackError, zenoh_error};
use hcswarm_core::{SimStateMsg, StatusMsg};
use hcswarm_policy_server::{DropReason, PolicyServer, ServerConfig};
use hcswarm_record::RecordingSummary;
use hcswarm_runtime::FleetOutcome;
use hcswarm_sim_node::{EpuckEmulator, SimNodeReport};
use hcswarm_task::TaskConfig;
use hcswarm_transport::ZenohEndpoints;
use hcswarm_transport::loopback::peer_of;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Longest the shutdown waits for each robot's last status to reach the hub.
const LAST_STATUS_WAIT: Duration = Duration::from_secs(2);

pub(crate) enum RunningWorld {
    Node(Option<JoinHandle<Result<SimNodeReport, hcswarm_sim_node::NodeError>>>),
    Emulator(Arc<EpuckEmulator>),
    None,
}

/// A running swarm; drop it only through [`Stack::shutdown`] to get its report (a dropped
/// stack stops its parts all the same).
pub struct Stack {
    pub(crate) swarm: String,
    pub(crate) task: TaskConfig,
    pub(crate) robots: Vec<String>,
    pub(crate) hub: zenoh::Session,
    pub(crate) hub_endpoint: String,
    pub(crate) low_latency: bool,
    pub(crate) tokio: tokio::runtime::Runtime,
    pub(crate) server: Option<PolicyServer>,
    pub(crate) server_config: Option<ServerConfig>,
    pub(crate) _repository: Option<tempfile::TempDir>,
    pub(crate) view: Option<hcswarm_view::View>,
    pub(crate) recorder: Option<(hcswarm_record::Recorder, PathBuf)>,
    pub(crate) tap: Tap,
    pub(crate) fleets: Vec<Fleet>,
    pub(crate) stopped: Vec<FleetOutcome>,
    pub(crate) world: RunningWorld,
    pub(crate) world_stop: Arc<AtomicBool>,
    pub(crate) started: Instant,
    pub(crate) world_wall: Option<Duration>,
    pub(crate) launcher: Launcher,
}

impl Stack {
    pub fn swarm(&self) -> &str {
        &self.swarm
    }

    pub fn task(&self) -> &TaskConfig {
        &self.task
    }

    /// The team's robot ids, in the world's order.
    pub fn robots(&self) -> &[String] {
        &self.robots
    }

    /// The hub session: the tap and the recorder listen on it, and what a test puts on it
    /// reaches every part.
    pub fn hub(&self) -> &zenoh::Session {
        &self.hub
    }

    /// The endpoint every part connects to, e.g. `tcp/127.0.0.1:40123`.
    pub fn hub_endpoint(&self) -> &str {
        &self.hub_endpoint
    }

    /// The endpoints of one more peer of this swarm (a test's forger, a second server).
    pub fn peer_endpoints(&self) -> ZenohEndpoints {
        let mut endpoints = peer_of(&self.hub_endpoint);
        endpoints.low_latency = self.low_latency;
        endpoints
    }

    /// Opens one more peer session of this swarm.
    pub fn open_peer(&self) -> Result<zenoh::Session, StackError> {
        hcswarm_transport::open_session(&self.peer_endpoints()).map_err(zenoh_error)
    }

    /// Where `robot`'s runtime serves its Prometheus metrics (with `metrics_addr` set by
    /// [`crate::StackBuilder::runtime_config`]), once it has started.
    pub fn metrics_addr(&self, robot: &str) -> Option<std::net::SocketAddr> {
        self.launcher
            .metrics
            .lock()
            .expect("not poisoned")
            .get(robot)
            .copied()
    }

    /// The policy server, while it runs.
    pub fn server(&self) -> Option<&PolicyServer> {
        self.server.as_ref()
    }

    /// The admin API's base URL, while the server runs.
    pub fn admin_url(&self) -> Option<String> {
        self.server
            .as_ref()
            .map(|s| format!("http://{}", s.admin_addr))
    }

    /// The admin API's bearer token.
    pub fn admin_token(&self) -> Option<&str> {
        self.server_config.as_ref().map(|c| c.token.as_str())
    }

    /// The live view's page, when one was asked for.
    pub fn view_url(&self) -> Option<String> {
        self.view.as_ref().map(|v| v.url())
    }

    /// The live view, when one was asked for.
    pub fn view(&self) -> Option<&hcswarm_view::View> {
        self.view.as_ref()
    }

    /// Where the recording goes, when one was asked for.
    pub fn recording_path(&self) -> Option<&Path> {
        self.recorder.as_ref().map(|(_, p)| p.as_path())
    }

    /// What the hub heard: statuses, episodes, the first episode's states.
    pub fn tap(&self) -> &Tap {
        &self.tap
    }

    /// The E-puck2 emulator, with [`crate::World::Emulator`] (its fault injectors); a
    /// clone must be dropped before the world is waited for.
    pub fn emulator(&self) -> Option<Arc<EpuckEmulator>> {
        match &self.world {
            RunningWorld::Emulator(e) => Some(e.clone()),
            _ => None,
        }
    }

    /// The async runtime the server and the view run on.
    pub fn tokio(&self) -> &tokio::runtime::Runtime {
        &self.tokio
    }

    /// Asks the world to stop after its current tick (the view's SIGINT).
    pub fn stop_world(&self) {
        self.world_stop.store(true, Ordering::Relaxed);
        if let RunningWorld::Emulator(e) = &self.world {
            e.stop();
        }
    }

    /// Waits until the world has run its episodes (or was stopped) and returns its report.
    /// A world already waited for, or none, reports nothing.
    pub fn wait_world(&mut self) -> Result<SimNodeReport, StackError> {
        let report = match std::mem::replace(&mut self.world, RunningWorld::None) {
            RunningWorld::Node(Some(handle)) => handle
                .join()
                .map_err(|_| StackError::Panicked("the simulator node"))??,
            RunningWorld::Emulator(emulator) => Arc::into_inner(emulator)
                .ok_or(StackError::Config(
                    "the emulator is still shared: drop the clones of Stack::emulator first".into(),
                ))?
                .join()?,
            RunningWorld::Node(None) | RunningWorld::None => SimNodeReport::default(),
        };
        self.world_wall.get_or_insert(self.started.elapsed());
        Ok(report)
    }

    /// Stops one robot's runtime (its wheels stop, its last status goes out) and returns
    /// its outcome; `None` if it is unknown or shares its session with others
    /// ([`crate::Sessions::Shared`]).
    pub fn stop_robot(&mut self, robot: &str) -> Option<FleetOutcome> {
        let at = self
            .fleets
            .iter()
            .position(|f| f.robots.len() == 1 && f.robots[0] == robot)?;
        let mut fleet = self.fleets.remove(at);
        let outcome = fleet.join().pop()?;
        self.stopped.push(outcome.clone());
        Some(outcome)
    }

    /// Starts a robot again that [`Stack::stop_robot`] stopped, with its configuration and
    /// adapter as at start-up, on a session and thread of its own.
    pub fn restart_robot(&mut self, robot: &str) -> Result<(), StackError> {
        if self
            .fleets
            .iter()
            .any(|f| f.robots.iter().any(|r| r == robot))
        {
            return Err(StackError::Config(format!("{robot} is running")));
        }
        let fleet = self.launcher.spawn(&[robot.to_owned()])?;
        self.fleets.push(fleet);
        Ok(())
    }

    /// Stops the policy server (as a crash would, for its robots); [`Stack::restart_server`]
    /// brings it back on the same repository.
    pub fn stop_server(&mut self) {
        if let Some(server) = self.server.take() {
            self.tokio.block_on(server.shutdown());
        }
    }

    /// Starts the policy server again on its repository (serving the active bundle it had).
    pub fn restart_server(&mut self) -> Result<(), StackError> {
        self.stop_server();
        let Some(mut config) = self.server_config.clone() else {
            return Err(StackError::Config(
                "this stack runs no policy server".into(),
            ));
        };
        config.initial_bundle = None;
        self.server = Some(self.tokio.block_on(PolicyServer::start(config))?);
        Ok(())
    }

    /// Stops everything, the wheels first: every runtime stops its robot and sends its
    /// last status (waited for), then the policy server (its counters read), the view, the
    /// world and the recorder.
    pub fn shutdown(mut self) -> Result<StackReport, StackError> {
        let heard: BTreeMap<String, u64> = self.tap.with(|s| s.status_counts.clone());
        let mut robots = std::mem::take(&mut self.stopped);
        for fleet in &mut self.fleets {
            robots.extend(fleet.join());
        }
        let running: Vec<String> = robots
            .iter()
            .filter(|o| o.result.is_ok())
            .map(|o| o.robot.clone())
            .collect();
        self.tap.wait_for(LAST_STATUS_WAIT, |s| {
            running.iter().all(|r| {
                s.status_counts.get(r).copied().unwrap_or(0) > heard.get(r).copied().unwrap_or(0)
            })
        });
        let messages = self.server.as_ref().map(|server| {
            let metrics = server.metrics();
            MessageAccount {
                observations_sent: robots
                    .iter()
                    .filter_map(|o| o.result.as_ref().ok())
                    .map(|r| r.ticks)
                    .sum(),
                received: metrics.observations.get(),
                dropped: DropReason::ALL
                    .iter()
                    .map(|&r| (r.label(), metrics.dropped(r)))
                    .filter(|&(_, n)| n > 0)
                    .collect(),
                answered: metrics.actions.get(),
                late_answers: robots
                    .iter()
                    .filter_map(|o| o.result.as_ref().ok())
                    .map(|r| r.late_actions)
                    .sum(),
            }
        });
        self.stop_server();
        if let Some(view) = self.view.take() {
            self.tokio.block_on(view.shutdown());
        }
        self.stop_world();
        let world = match &self.world {
            RunningWorld::None => None,
            _ => Some(self.wait_world()?),
        };
        let recording = match self.recorder.take() {
            Some((recorder, path)) => {
                Some(recorder.finish().map_err(|source| StackError::Record {
                    path: path.display().to_string(),
                    source,
                })?)
            }
            None => None,
        };
        let TapState {
            statuses,
            first_episode,
            message_counts,
            ..
        } = self.tap.snapshot();
        Ok(StackReport {
            world,
            robots,
            messages,
            statuses,
            first_episode,
            message_counts,
            recording,
            world_wall: self.world_wall,
        })
    }
}

impl Drop for Stack {
    /// A stack dropped without [`Stack::shutdown`] still stops its robots and its world.
    fn drop(&mut self) {
        for fleet in &self.fleets {
            fleet.stop.store(true, Ordering::Relaxed);
        }
        self.stop_world();
    }
}

/// What a swarm did, from [`Stack::shutdown`].
#[derive(Debug)]
pub struct StackReport {
    /// The world's report, when it had not been waited for already.
    pub world: Option<SimNodeReport>,
    /// Every robot's outcome (its runtime's report, or why it could not run).
    pub robots: Vec<FleetOutcome>,
    /// Where every robot-tick's messages went, with a policy server.
    pub messages: Option<MessageAccount>,
    /// Every robot's last status.
    pub statuses: BTreeMap<String, StatusMsg>,
    /// The simulator's states of episode 0.
    pub first_episode: Vec<SimStateMsg>,
    /// Messages the hub heard per key, with [`crate::StackBuilder::count_messages`].
    pub message_counts: BTreeMap<String, u64>,
    /// The recording's summary, when one was made.
    pub recording: Option<RecordingSummary>,
    /// From the start to the world's end.
    pub world_wall: Option<Duration>,
}

impl StackReport {
    fn sum(&self, field: impl Fn(&hcswarm_runtime::RuntimeReport) -> u64) -> u64 {
        self.robots
            .iter()
            .filter_map(|o| o.result.as_ref().ok())
            .map(field)
            .sum()
    }

    /// Control ticks run, over every robot.
    pub fn robot_ticks(&self) -> u64 {
        self.sum(|r| r.ticks)
    }

    /// Ticks on which a robot stopped, over every robot.
    pub fn stopped_ticks(&self) -> u64 {
        self.sum(|r| r.stopped_ticks)
    }

    /// Ticks on which the safety filter changed a command, over every robot.
    pub fn interventions(&self) -> u64 {
        self.sum(|r| r.interventions)
    }
}

/// The run's message accounting, the runtimes' and the policy server's counters side by
/// side: a stopped tick is an observation the server never got, one it dropped (by
/// reason), or an answer that did not come back in time.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct MessageAccount {
    /// Observations the runtimes published (one per tick).
    pub observations_sent: u64,
    /// Observations the policy server decoded.
    pub received: u64,
    /// Observations the server dropped, by reason (only reasons that occurred).
    pub dropped: BTreeMap<&'static str, u64>,
    /// Actions the server published.
    pub answered: u64,
    /// Actions that reached their robot after the tick's deadline.
    pub late_answers: u64,
}

impl std::fmt::Display for MessageAccount {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "messages: {} observations sent, {} received by the policy server",
            self.observations_sent, self.received
        )?;
        if !self.dropped.is_empty() {
            let reasons: Vec<String> = self
                .dropped
                .iter()
                .map(|(reason, n)| format!("{n} {reason}"))
                .collect();
            write!(f, " (dropped: {})", reasons.join(", "))?;
        }
        write!(
            f,
            ", {} answered, {} answers late",
            self.answered, self.late_answers
        )
    }
}
