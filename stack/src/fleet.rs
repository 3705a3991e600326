//! The robots' side of a stack: groups of runtimes on one session each (`run_fleet`), each
//! group with its own thread and stop flag, started again on demand.

use crate::builder::{AdapterContext, AdapterFactory};
use crate::{StackError, zenoh_error};
use hcswarm_runtime::{FleetOutcome, Runtime, RuntimeConfig, run_fleet};
use hcswarm_transport::{ZenohEndpoints, open_session};
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

/// Robots run by one `run_fleet` on one session, stopped together.
pub(crate) struct Fleet {
    pub robots: Vec<String>,
    pub stop: Arc<AtomicBool>,
    pub handle: Option<JoinHandle<Vec<FleetOutcome>>>,
}

impl Fleet {
    /// Stops the fleet's robots (each runtime stops its wheels and sends a last status)
    /// and returns their outcomes.
    pub fn join(&mut self) -> Vec<FleetOutcome> {
        self.stop.store(true, Ordering::Relaxed);
        match self.handle.take().map(JoinHandle::join) {
            Some(Ok(outcomes)) => outcomes,
            Some(Err(_)) => self
                .robots
                .iter()
                .map(|robot| FleetOutcome {
                    robot: robot.clone(),
                    result: Err("its fleet's thread panicked".into()),
                    latencies: None,
                })
                .collect(),
            None => Vec::new(),
        }
    }
}

/// A robot the stack can start: its runtime's configuration, its place in the team and
/// its adapter's factory.
#[derive(Clone)]
pub(crate) struct Member {
    pub config: RuntimeConfig,
    pub index: usize,
    pub factory: AdapterFactory,
}

/// Starts fleets of the stack's robots, at start-up and again after a stop.
pub(crate) struct Launcher {
    pub peer: ZenohEndpoints,
    pub members: BTreeMap<String, Member>,
    /// The E-puck2 emulator's port per robot index.
    pub emulator: Vec<SocketAddr>,
    /// Where each robot's runtime serves its metrics, as they come up.
    pub metrics: Arc<Mutex<BTreeMap<String, SocketAddr>>>,
}

impl Launcher {
    /// Starts `robots` on one new session and one thread.
    pub fn spawn(&self, robots: &[String]) -> Result<Fleet, StackError> {
        let members: Vec<Member> = robots
            .iter()
            .map(|r| {
                self.members
                    .get(r)
                    .cloned()
                    .ok_or_else(|| StackError::Config(format!("{r} is no robot of this stack")))
            })
            .collect::<Result<_, _>>()?;
        let session = open_session(&self.peer).map_err(zenoh_error)?;
        let stop = Arc::new(AtomicBool::new(false));
        let thread_stop = stop.clone();
        let emulator = self.emulator.clone();
        let metrics = self.metrics.clone();
        let handle = std::thread::Builder::new()
            .name(format!("fleet {}", robots[0]))
            .spawn(move || {
                let configs = members.iter().map(|m| m.config.clone()).collect();
                let adapter = |runtime: &Runtime| {
                    let config = runtime.config();
                    let member = members
                        .iter()
                        .find(|m| m.config.robot == config.robot)
                        .expect("every config is a member's");
                    if let Some(addr) = runtime.metrics_addr() {
                        metrics
                            .lock()
                            .expect("not poisoned")
                            .insert(config.robot.clone(), addr);
                    }
                    (member.factory)(&AdapterContext {
                        session: runtime.session(),
                        config,
                        metrics_addr: runtime.metrics_addr(),
                        index: member.index,
                        emulator: emulator.get(member.index).copied(),
                    })
                };
                run_fleet(&session, configs, adapter, &thread_stop)
            })
            .map_err(|source| StackError::Io {
                what: "starting a robot's thread",
                source,
            })?;
        Ok(Fleet {
            robots: robots.to_vec(),
            stop,
            handle: Some(handle),
        })
    }
}
