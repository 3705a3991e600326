//! The inference service: observations in over Zenoh, actions out.
//!
//! A Zenoh callback decodes each observation (dropping and counting malformed ones) and
//! puts it in the robot's slot of the [`Inbox`]; one worker thread, off the async executor,
//! takes batches of at most one robot each, round robin, keeps each robot's last H
//! observations, runs the active bundle and publishes the action answering each robot's
//! newest observation. A robot's slot holds at most [`SLOT_DEPTH`] observations: a robot
//! that floods only overwrites its own oldest ones, and costs the others one batch row.
//! The worker takes the active bundle once per batch, so a swap never splits a batch and
//! queued observations survive it.

use crate::metrics::{DropReason, Hop, Metrics};
use arc_swap::ArcSwapOption;
use hcswarm_core::ObservationHistory;
use hcswarm_core::{
    ActionMsg, OBSERVATION_LAYOUT_VERSION, ObservationMsg, RobotTopic, SwarmKeys, WIRE_VERSION,
    WireError, WireMessage,
};
use hcswarm_inference::{BatchInput, BatchOutput, Engine};
use std::collections::{HashMap, VecDeque};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Condvar, Mutex, PoisonError};
use std::time::Instant;
use zenoh::Wait;

pub use hcswarm_inference::MAX_BATCH;

/// Observations a robot's slot holds before its oldest is dropped. All of them enter the
/// robot's history, in order (the consensus sees every tick, as in training); only the
/// newest is answered, since a runtime waits for the answer to its newest tick alone.
pub const SLOT_DEPTH: usize = 16;

/// Most robots the server keeps a history for when it serves a whole swarm (no robot list):
/// beyond it, the robot heard from longest ago is forgotten.
pub const MAX_ROBOTS: usize = 4096;

/// Observations waiting for the worker, one slot per robot.
#[derive(Default)]
pub struct Inbox {
    state: Mutex<InboxState>,
    ready: Condvar,
}

#[derive(Default)]
struct InboxState {
    slots: HashMap<String, VecDeque<Incoming>>,
    /// Robots with a non-empty slot, in the order they are served.
    turn: VecDeque<String>,
    closed: bool,
    /// The worker is to look up from its queue (a standby took over).
    woken: bool,
}

impl Inbox {
    /// Queues an observation in its robot's slot, dropping (and counting) the slot's oldest
    /// when full, or the observation itself when [`MAX_ROBOTS`] robots are waiting.
    pub fn push(&self, inc: Incoming, metrics: &Metrics) {
        let mut s = self.state.lock().unwrap_or_else(PoisonError::into_inner);
        let waiting = s.slots.len();
        match s.slots.get_mut(&inc.key_robot) {
            Some(slot) => {
                if slot.len() >= SLOT_DEPTH {
                    slot.pop_front();
                    metrics.drop_observation(DropReason::Overflow);
                }
                slot.push_back(inc);
            }
            None if waiting >= MAX_ROBOTS => {
                metrics.drop_observation(DropReason::TooManyRobots);
                return;
            }
            None => {
                s.turn.push_back(inc.key_robot.clone());
                s.slots.insert(inc.key_robot.clone(), VecDeque::from([inc]));
            }
        }
        drop(s);
        self.ready.notify_one();
    }

    /// Waits for work and moves the slots of up to `max` robots into `out`, the robot
    /// waiting longest first; `false` once closed and empty.
    pub fn take(&self, max: usize, out: &mut Vec<VecDeque<Incoming>>) -> bool {
        let mut s = self.state.lock().unwrap_or_else(PoisonError::into_inner);
        while s.turn.is_empty() && !s.woken {
            if s.closed {
                return false;
            }
            s = self.ready.wait(s).unwrap_or_else(PoisonError::into_inner);
        }
        s.woken = false;
        while out.len() < max {
            let Some(robot) = s.turn.pop_front() else {
                break;
            };
            if let Some(slot) = s.slots.remove(&robot) {
                out.push(slot);
            }
        }
        true
    }

    /// Wakes the worker with or without work (a standby taking over sends what it holds).
    pub fn wake(&self) {
        self.state
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .woken = true;
        self.ready.notify_all();
    }

    /// No more observations: the worker ends once it has answered what waits.
    pub fn close(&self) {
        self.state
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .closed = true;
        self.ready.notify_all();
    }
}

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
    /// The inference worker's last caught panic: when, and its message.
    pub fault: Mutex<Option<(Instant, String)>>,
    /// Whether answers go out: always without failover; with it, while this server is the
    /// longest-running of the swarm's (a standby computes every answer and holds it).
    pub serving: std::sync::atomic::AtomicBool,
    /// Infer each robot on its own ([`ServerConfig::reproducible`](crate::ServerConfig)).
    pub reproducible: bool,
}

/// A standby's answers younger than this go out when it takes over: the ticks the
/// primary had not answered when it died (a runtime applies the first answer to its tick
/// and counts any other as late, so a tick is never acted on twice).
pub const HELD_ANSWER_AGE: std::time::Duration = std::time::Duration::from_millis(100);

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

/// A robot's recent observations, its agent index and when it was last heard from.
struct RobotHistory {
    history: ObservationHistory,
    agent_index: Option<usize>,
    last_batch: u64,
    /// Whether its missing agent index was logged (once per robot, not per tick).
    warned: bool,
}

/// A robot's agent index for bundles with one actor per index: its position in the served
/// list when one is given, otherwise the number its id ends with (`robot-2` is 2); never
/// the order robots happen to arrive in.
pub fn agent_index(served: &[String], robot: &str) -> Option<usize> {
    if !served.is_empty() {
        return served.iter().position(|r| r == robot);
    }
    let digits = robot.len() - robot.trim_end_matches(|c: char| c.is_ascii_digit()).len();
    robot[robot.len() - digits..].parse().ok()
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
    /// Whether the action publishers send express: while this worker answers at most
    /// [`hcswarm_transport::EXPRESS_UP_TO_ROBOTS`] robots (see [`Worker::publish`]).
    express: bool,
    /// Each known robot's observation key, declared in this session so Zenoh keeps the
    /// route of its messages instead of matching every one against every key it knows
    /// (without it, the cost per message grew with the swarm: 46 % of a 1000-robot host).
    declared: HashMap<String, zenoh::key_expr::KeyExpr<'static>>,
    /// A standby's newest answer per robot, and when it was computed.
    held: HashMap<String, (Instant, Vec<u8>)>,
    batches: u64,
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
            express: hcswarm_transport::express_for(robot_order.len()),
            robot_order,
            histories: HashMap::new(),
            publishers: HashMap::new(),
            declared: HashMap::new(),
            held: HashMap::new(),
            batches: 0,
            obs: Vec::new(),
            history: Vec::new(),
        }
    }

    /// Runs until the inbox is closed and empty. A panic while answering a batch is caught
    /// and counted, its robots get no answer (so each stops by its deadline), the fault is
    /// reported by `/v2/health/ready`, and the worker carries on with the next batch.
    pub fn run(mut self, inbox: &Inbox) {
        let mut slots = Vec::with_capacity(MAX_BATCH);
        while inbox.take(MAX_BATCH, &mut slots) {
            self.send_held();
            if slots.is_empty() {
                continue;
            }
            let dequeued = Instant::now();
            for inc in slots.iter().flatten() {
                let queued = dequeued.saturating_duration_since(inc.received);
                self.shared.metrics.hop(Hop::Queue, queued.as_secs_f64());
            }
            let answered = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                self.answer(&mut slots, dequeued)
            }));
            if let Err(panic) = answered {
                let what = panic
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| panic.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "a panic".into());
                tracing::error!("the inference worker panicked ({what}); carrying on");
                self.shared.metrics.worker_panics.inc();
                *self
                    .shared
                    .fault
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner) = Some((Instant::now(), what));
            }
            slots.clear();
        }
    }

    fn answer(&mut self, slots: &mut [VecDeque<Incoming>], dequeued: Instant) {
        let Some(active) = self.shared.active.load_full() else {
            for _ in slots.iter().flatten() {
                self.shared.metrics.drop_observation(DropReason::NoBundle);
            }
            return;
        };
        self.batches += 1;
        let batch = self.newest_of_each(slots, active.engine.manifest());
        if let Some(last) = batch.last() {
            *self
                .shared
                .last_observation
                .lock()
                .unwrap_or_else(PoisonError::into_inner) = Some(last.msg.obs.clone());
        }
        for (actor, group) in self
            .by_actor(&batch, active.engine.actor_count())
            .into_iter()
            .enumerate()
        {
            if group.is_empty() {
                continue;
            }
            if let Some((out, inferred)) = self.infer_group(&active, actor, &group, dequeued) {
                self.publish_answers(&active, &group, &out, inferred);
            }
        }
    }

    /// Every usable observation of the slots enters its robot's history in order; the
    /// newest of each slot is answered.
    fn newest_of_each(
        &mut self,
        slots: &mut [VecDeque<Incoming>],
        m: &hcswarm_bundle::Manifest,
    ) -> Vec<Incoming> {
        let (d, h) = (m.observation.size, m.history);
        let mut batch: Vec<Incoming> = Vec::with_capacity(slots.len());
        for slot in slots.iter_mut() {
            let mut newest = None;
            while let Some(inc) = slot.pop_front() {
                let ok = inc.msg.layout == OBSERVATION_LAYOUT_VERSION
                    && inc.msg.task == m.task
                    && inc.msg.obs.len() == d
                    && inc.msg.obs.iter().all(|v| v.is_finite());
                if !ok {
                    self.shared.metrics.drop_observation(DropReason::Mismatch);
                    continue;
                }
                if !self.histories.contains_key(&inc.key_robot) {
                    self.make_room();
                    self.declare_route(&inc.key_robot);
                    let index = agent_index(&self.robot_order, &inc.key_robot);
                    self.histories.insert(
                        inc.key_robot.clone(),
                        RobotHistory {
                            history: ObservationHistory::new(),
                            agent_index: index,
                            last_batch: 0,
                            warned: false,
                        },
                    );
                }
                let entry = self.histories.get_mut(&inc.key_robot).expect("inserted");
                entry.last_batch = self.batches;
                entry
                    .history
                    .push(inc.msg.episode, inc.msg.seq, &inc.msg.obs, h);
                if newest.replace(inc).is_some() {
                    self.shared.metrics.drop_observation(DropReason::Superseded);
                }
            }
            batch.extend(newest);
        }
        batch
    }

    /// The batch grouped by actor: one group, unless the bundle has one actor per agent
    /// index (a robot without an index among them is dropped, and warned of once).
    fn by_actor<'b>(&mut self, batch: &'b [Incoming], actors: usize) -> Vec<Vec<&'b Incoming>> {
        let mut groups: Vec<Vec<&Incoming>> = vec![Vec::new(); actors];
        for inc in batch {
            let robot = self
                .histories
                .get_mut(&inc.key_robot)
                .expect("in the history");
            let index = if actors == 1 {
                Some(0)
            } else {
                robot.agent_index.filter(|&i| i < actors)
            };
            match index {
                Some(i) => groups[i].push(inc),
                None => {
                    if !std::mem::replace(&mut robot.warned, true) {
                        tracing::warn!(
                            "{} has no agent index among the bundle's {actors} actors: not answered",
                            inc.key_robot
                        );
                    }
                    self.shared
                        .metrics
                        .drop_observation(DropReason::UnknownAgent);
                }
            }
        }
        groups
    }

    /// One actor's inference over its group, timed; `None` (counted) when it failed.
    fn infer_group(
        &mut self,
        active: &ActiveBundle,
        actor: usize,
        group: &[&Incoming],
        dequeued: Instant,
    ) -> Option<(BatchOutput, Instant)> {
        let h = active.engine.manifest().history;
        let d = active.engine.manifest().observation.size;
        self.obs.clear();
        self.history.clear();
        for inc in group {
            self.obs.extend_from_slice(&inc.msg.obs);
            self.histories[&inc.key_robot]
                .history
                .extend_into(&mut self.history);
        }
        debug_assert_eq!(self.history.len(), group.len() * h * d);
        let started = Instant::now();
        let prepared = started.saturating_duration_since(dequeued).as_secs_f64();
        for _ in group {
            self.shared.metrics.hop(Hop::Prepare, prepared);
        }
        let infer = if self.shared.reproducible {
            Engine::infer_each
        } else {
            Engine::infer
        };
        let result = infer(
            &active.engine,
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
        for _ in group {
            metrics.hop(Hop::Inference, inference);
        }
        metrics.batch_size.observe(group.len() as f64);
        let failed = |why: String| {
            tracing::error!("{why}");
            for _ in group {
                metrics.drop_observation(DropReason::InferenceError);
            }
            None
        };
        match result {
            Ok(out) if out.actions.len() == group.len() => Some((out, inferred)),
            Ok(out) => failed(format!(
                "the bundle answered {} rows for {} robots",
                out.actions.len(),
                group.len()
            )),
            Err(e) => failed(format!("inference failed for {} robots: {e}", group.len())),
        }
    }

    /// Each robot of the group gets its action, unless it is not finite.
    fn publish_answers(
        &mut self,
        active: &ActiveBundle,
        group: &[&Incoming],
        out: &BatchOutput,
        inferred: Instant,
    ) {
        let stamp_ns = now_ns();
        for (i, inc) in group.iter().enumerate() {
            if !out.actions[i].iter().all(|v| v.is_finite()) {
                // Never an action the robot would have to repair: no answer, it stops.
                self.shared.metrics.drop_observation(DropReason::NonFinite);
                continue;
            }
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

    /// Forgets the robot heard from longest ago when [`MAX_ROBOTS`] are known.
    fn make_room(&mut self) {
        if self.histories.len() < MAX_ROBOTS {
            return;
        }
        if let Some(oldest) = self
            .histories
            .iter()
            .min_by_key(|(_, h)| h.last_batch)
            .map(|(r, _)| r.clone())
        {
            self.histories.remove(&oldest);
            self.publishers.remove(&oldest);
            self.declared.remove(&oldest);
        }
    }

    /// Declares `robot`'s observation key in this session (see `declared`).
    fn declare_route(&mut self, robot: &str) {
        let Ok(key) = self.keys.robot(robot, RobotTopic::Obs) else {
            return;
        };
        match self.session.declare_keyexpr(key).wait() {
            Ok(k) => {
                self.declared.insert(robot.to_owned(), k);
            }
            Err(e) => tracing::warn!("cannot declare {robot}'s observation key: {e}"),
        }
    }

    /// Having taken over, sends the held answers still young enough to be of use.
    fn send_held(&mut self) {
        if self.held.is_empty() || !self.shared.serving.load(Ordering::Acquire) {
            return;
        }
        let held: Vec<_> = self.held.drain().collect();
        let mut sent = 0;
        for (robot, (at, payload)) in held {
            if at.elapsed() < HELD_ANSWER_AGE {
                self.publish(&robot, payload);
                sent += 1;
            }
        }
        tracing::warn!("took over serving; sent {sent} answers the primary had left");
    }

    fn publish(&mut self, robot: &str, payload: Vec<u8>) {
        if !self.shared.serving.load(Ordering::Acquire) {
            self.held
                .insert(robot.to_owned(), (Instant::now(), payload));
            return;
        }
        if !self.publishers.contains_key(robot) {
            // Every action publisher follows the swarm's size, not the count when it was
            // declared: an express message takes a transmit batch of its own, so a large
            // swarm whose first robots kept express publishers burst that many batches a
            // tick into the queue, and a few milliseconds' stall of the transmit task on a
            // loaded host dropped a run of 10-24 answers (`demo --agents 100`: robots
            // stopped for a tick, every observation received and answered). Past the bound
            // they are declared again, batched.
            if self.express && !hcswarm_transport::express_for(self.publishers.len() + 1) {
                self.express = false;
                self.publishers.clear();
            }
            let key = match self.keys.robot(robot, RobotTopic::Action) {
                Ok(k) => k,
                Err(e) => {
                    tracing::warn!("cannot answer robot {robot:?}: {e}");
                    return;
                }
            };
            // Under congestion an action is dropped rather than waited on: one slow robot's
            // link must not hold the worker (the robot stops by its deadline).
            let publisher = self
                .session
                .declare_publisher(key)
                .congestion_control(zenoh::qos::CongestionControl::Drop)
                // Sent at once, not held back for batching: a control loop waits on it; for a
                // large swarm batched with the others of its batch (`express_for`).
                .express(self.express)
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

#[cfg(test)]
mod tests {
    use super::*;

    fn incoming(robot: &str, seq: u64) -> Incoming {
        Incoming {
            key_robot: robot.into(),
            msg: ObservationMsg {
                wire: WIRE_VERSION,
                robot: robot.into(),
                episode: 0,
                seq,
                stamp_ns: 0,
                task: hcswarm_core::Task::Rendezvous,
                layout: OBSERVATION_LAYOUT_VERSION,
                obs: vec![0.0; 4],
            },
            received: Instant::now(),
        }
    }

    #[test]
    fn the_inbox_serves_robots_in_turn_and_bounds_each_slot() {
        let inbox = Inbox::default();
        let metrics = Metrics::default();
        for seq in 0..1000 {
            inbox.push(incoming("flood", seq), &metrics);
        }
        inbox.push(incoming("calm", 0), &metrics);
        let mut out = Vec::new();
        assert!(inbox.take(MAX_BATCH, &mut out));
        assert_eq!(out.len(), 2, "one slot per robot");
        let flood: Vec<u64> = out[0].iter().map(|i| i.msg.seq).collect();
        assert_eq!(
            flood,
            ((1000 - SLOT_DEPTH as u64)..1000).collect::<Vec<_>>()
        );
        assert_eq!(out[1][0].key_robot, "calm");
        assert_eq!(
            metrics.dropped(DropReason::Overflow),
            1000 - SLOT_DEPTH as u64
        );
        // At most `max` robots per batch, the rest keep their turn.
        out.clear();
        for r in 0..5 {
            inbox.push(incoming(&format!("r{r}"), 0), &metrics);
        }
        assert!(inbox.take(3, &mut out));
        assert_eq!(out.len(), 3);
        out.clear();
        assert!(inbox.take(3, &mut out));
        assert_eq!(
            out.iter()
                .map(|s| s[0].key_robot.as_str())
                .collect::<Vec<_>>(),
            ["r3", "r4"]
        );
        inbox.close();
        out.clear();
        assert!(!inbox.take(3, &mut out));
    }

    #[test]
    fn the_inbox_refuses_new_robots_beyond_its_bound() {
        let inbox = Inbox::default();
        let metrics = Metrics::default();
        for r in 0..MAX_ROBOTS + 10 {
            inbox.push(incoming(&format!("random-name-{r}"), 0), &metrics);
        }
        assert_eq!(metrics.dropped(DropReason::TooManyRobots), 10);
    }

    #[test]
    fn agent_indices_are_explicit() {
        let listed = vec!["b".to_owned(), "a".to_owned()];
        assert_eq!(agent_index(&listed, "a"), Some(1));
        assert_eq!(agent_index(&listed, "robot-0"), None);
        assert_eq!(agent_index(&[], "robot-12"), Some(12));
        assert_eq!(agent_index(&[], "epuck4021"), Some(4021));
        assert_eq!(agent_index(&[], "visitor"), None);
    }
}
