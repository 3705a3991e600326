//! The inference service: observations in over Zenoh, actions out.
//!
//! A Zenoh callback decodes each observation (dropping and counting malformed ones) and
//! queues it; one worker thread, off the async executor, drains the queue, batches the
//! robots that arrived together, keeps each robot's last H observations, runs the active
//! bundle and publishes one action per observation. The worker takes the active bundle
//! once per batch, so a swap never splits a batch and queued observations survive it.

use crate::engine::{BatchInput, Engine};
use crate::metrics::{DropReason, Hop, Metrics};
use arc_swap::ArcSwapOption;
use hcswarm_core::ObservationHistory;
use hcswarm_core::{
    ActionMsg, OBSERVATION_LAYOUT_VERSION, ObservationMsg, RobotTopic, SwarmKeys, WIRE_VERSION,
    WireError, WireMessage,
};
use std::collections::HashMap;
use std::sync::mpsc::Receiver;
use std::sync::{Arc, Mutex};
use std::time::Instant;
use zenoh::Wait;

/// Most observations answered by one batched inference.
pub const MAX_BATCH: usize = 256;

/// The active bundle, as the worker and the admin API share it.
pub struct ActiveBundle {
    pub engine: Engine,
    /// Name and version as recorded in the manifest.
    pub name: String,
    pub version: String,
}

/// State the service shares with the admin API.
pub struct ServiceShared {
    pub active: ArcSwapOption<ActiveBundle>,
    pub metrics: Metrics,
    /// The newest observation received, for trial inferences of new bundles.
    pub last_observation: Mutex<Option<Vec<f32>>>,
}

/// A decoded observation, the robot its key named, and when the callback had it.
pub struct Incoming {
    pub key_robot: String,
    pub msg: ObservationMsg,
    pub received: Instant,
}

/// Decodes one sample for the worker queue, counting what it drops.
pub fn decode_sample(
    keys: &SwarmKeys,
    key: &str,
    payload: &[u8],
    metrics: &Metrics,
) -> Option<Incoming> {
    let Some((robot, _)) = keys.parse_robot_key(key) else {
        metrics.drop_observation(DropReason::Mismatch);
        return None;
    };
    let received = Instant::now();
    match ObservationMsg::from_bytes(payload) {
        Ok(msg) if msg.robot == robot => {
            if msg.stamp_ns > 0 {
                let wire_ns = now_ns().saturating_sub(msg.stamp_ns);
                metrics.hop(Hop::Wire, wire_ns as f64 * 1e-9);
            }
            Some(Incoming {
                key_robot: robot.to_owned(),
                msg,
                received,
            })
        }
        Ok(_) => {
            metrics.drop_observation(DropReason::Mismatch);
            None
        }
        Err(WireError::Version { .. }) => {
            metrics.drop_observation(DropReason::WireVersion);
            None
        }
        Err(WireError::Malformed { .. }) => {
            metrics.drop_observation(DropReason::Malformed);
            None
        }
    }
}

/// A robot's recent observations and its agent index.
struct RobotHistory {
    history: ObservationHistory,
    agent_index: usize,
}

/// The worker: drains the queue and answers.
pub struct Worker {
    shared: Arc<ServiceShared>,
    session: zenoh::Session,
    keys: SwarmKeys,
    /// Agent index of each robot for bundles with one actor per index, from the served list.
    robot_order: Vec<String>,
    histories: HashMap<String, RobotHistory>,
    publishers: HashMap<String, zenoh::pubsub::Publisher<'static>>,
    // Batch buffers, reused.
    obs: Vec<f32>,
    history: Vec<f32>,
}

impl Worker {
    pub fn new(
        shared: Arc<ServiceShared>,
        session: zenoh::Session,
        keys: SwarmKeys,
        robot_order: Vec<String>,
    ) -> Self {
        Self {
            shared,
            session,
            keys,
            robot_order,
            histories: HashMap::new(),
            publishers: HashMap::new(),
            obs: Vec::new(),
            history: Vec::new(),
        }
    }

    /// Runs until every sender of `queue` is gone.
    pub fn run(mut self, queue: Receiver<Incoming>) {
        let mut pending = Vec::with_capacity(MAX_BATCH);
        while let Ok(first) = queue.recv() {
            pending.push(first);
            while pending.len() < MAX_BATCH {
                match queue.try_recv() {
                    Ok(m) => pending.push(m),
                    Err(_) => break,
                }
            }
            let dequeued = Instant::now();
            for inc in &pending {
                let queued = dequeued.saturating_duration_since(inc.received);
                self.shared.metrics.hop(Hop::Queue, queued.as_secs_f64());
            }
            self.answer(&mut pending, dequeued);
        }
    }

    fn answer(&mut self, pending: &mut Vec<Incoming>, dequeued: Instant) {
        let Some(active) = self.shared.active.load_full() else {
            for _ in pending.drain(..) {
                self.shared.metrics.drop_observation(DropReason::NoBundle);
            }
            return;
        };
        let m = active.engine.manifest();
        let (d, h) = (m.observation.size, m.history);
        // Drop what the bundle cannot answer.
        pending.retain(|inc| {
            let ok = inc.msg.layout == OBSERVATION_LAYOUT_VERSION
                && inc.msg.task == m.task
                && inc.msg.obs.len() == d
                && inc.msg.obs.iter().all(|v| v.is_finite());
            if !ok {
                self.shared.metrics.drop_observation(DropReason::Mismatch);
            }
            ok
        });
        if let Some(last) = pending.last() {
            *self.shared.last_observation.lock().expect("not poisoned") =
                Some(last.msg.obs.clone());
        }
        // Each robot at most once per batch, so its history advances in order.
        while !pending.is_empty() {
            let mut seen = std::collections::HashSet::new();
            let (batch, rest): (Vec<Incoming>, Vec<Incoming>) = pending
                .drain(..)
                .partition(|inc| seen.insert(inc.key_robot.clone()));
            *pending = rest;
            self.answer_batch(&active, batch, d, h, dequeued);
        }
    }

    fn answer_batch(
        &mut self,
        active: &ActiveBundle,
        batch: Vec<Incoming>,
        d: usize,
        h: usize,
        dequeued: Instant,
    ) {
        let actors = active.engine.actor_count();
        let next_index = self.histories.len();
        for inc in &batch {
            let order = &self.robot_order;
            let entry = self
                .histories
                .entry(inc.key_robot.clone())
                .or_insert_with(|| RobotHistory {
                    history: ObservationHistory::new(),
                    agent_index: order
                        .iter()
                        .position(|r| *r == inc.key_robot)
                        .unwrap_or(next_index),
                });
            entry
                .history
                .push(inc.msg.episode, inc.msg.seq, &inc.msg.obs, h);
        }
        // Group by actor (one group unless the bundle has one actor per agent index).
        let mut groups: Vec<Vec<&Incoming>> = vec![Vec::new(); actors];
        for inc in &batch {
            let idx = self.histories[&inc.key_robot].agent_index % actors;
            groups[idx].push(inc);
        }
        for (actor, group) in groups.into_iter().enumerate() {
            if group.is_empty() {
                continue;
            }
            self.obs.clear();
            self.history.clear();
            for inc in &group {
                self.obs.extend_from_slice(&inc.msg.obs);
                self.histories[&inc.key_robot]
                    .history
                    .extend_into(&mut self.history);
            }
            debug_assert_eq!(self.history.len(), group.len() * h * d);
            let started = Instant::now();
            let prepared = started.saturating_duration_since(dequeued).as_secs_f64();
            for _ in &group {
                self.shared.metrics.hop(Hop::Prepare, prepared);
            }
            let result = active.engine.infer(
                actor,
                &BatchInput {
                    obs: &self.obs,
                    history: &self.history,
                    batch: group.len(),
                },
            );
            let inferred = Instant::now();
            let metrics = &self.shared.metrics;
            let inference = inferred.saturating_duration_since(started).as_secs_f64();
            metrics.inference_seconds.observe(inference);
            for _ in &group {
                metrics.hop(Hop::Inference, inference);
            }
            metrics.batch_size.observe(group.len() as f64);
            let out = match result {
                Ok(out) => out,
                Err(e) => {
                    tracing::error!("inference failed for {} robots: {e}", group.len());
                    for _ in &group {
                        metrics.drop_observation(DropReason::InferenceError);
                    }
                    continue;
                }
            };
            let stamp_ns = now_ns();
            for (i, inc) in group.iter().enumerate() {
                let msg = ActionMsg {
                    wire: WIRE_VERSION,
                    robot: inc.key_robot.clone(),
                    episode: inc.msg.episode,
                    seq: inc.msg.seq,
                    stamp_ns,
                    bundle: active.name.clone(),
                    bundle_version: active.version.clone(),
                    action: out.actions[i],
                    classes: out.classes.get(i).cloned().unwrap_or_default(),
                };
                self.publish(&inc.key_robot, msg.to_bytes());
                let published = inferred.elapsed().as_secs_f64();
                self.shared.metrics.hop(Hop::Publish, published);
            }
        }
    }

    fn publish(&mut self, robot: &str, payload: Vec<u8>) {
        if !self.publishers.contains_key(robot) {
            let key = match self.keys.robot(robot, RobotTopic::Action) {
                Ok(k) => k,
                Err(e) => {
                    tracing::warn!("cannot answer robot {robot:?}: {e}");
                    return;
                }
            };
            // Actions are reliable and block rather than drop under congestion: every
            // observation gets its answer, and runtimes discard the ones that come late.
            let publisher = self
                .session
                .declare_publisher(key)
                .congestion_control(zenoh::qos::CongestionControl::Block)
                // Sent at once, not held back for batching: a control loop waits on it.
                .express(true)
                .wait();
            match publisher {
                Ok(p) => {
                    self.publishers.insert(robot.to_owned(), p);
                }
                Err(e) => {
                    tracing::error!("cannot declare a publisher for {robot}: {e}");
                    return;
                }
            }
        }
        if let Err(e) = self.publishers[robot].put(payload).wait() {
            tracing::warn!("publishing the action of {robot} failed: {e}");
        } else {
            self.shared.metrics.actions.inc();
        }
    }
}

/// Nanoseconds since the Unix epoch.
pub fn now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}
