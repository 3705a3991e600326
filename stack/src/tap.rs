//! What the swarm says about itself, as the stack's hub hears it: every robot's latest
//! status, finished episodes, the simulator's progress and, when asked, the first
//! episode's states.

use hcswarm_core::{EpisodeMsg, RobotTopic, SimStateMsg, StatusMsg, SwarmKeys, WireMessage};
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use zenoh::Wait;
use zenoh::pubsub::Subscriber;

/// Called with every finished episode as it arrives.
pub type EpisodeCallback = Arc<dyn Fn(&EpisodeMsg) + Send + Sync>;

/// Everything the tap has heard.
#[derive(Clone, Debug, Default)]
pub struct TapState {
    /// Each robot's latest status.
    pub statuses: BTreeMap<String, StatusMsg>,
    /// Statuses heard per robot, to wait for the next one.
    pub status_counts: BTreeMap<String, u64>,
    /// Every finished episode, in arrival order.
    pub episodes: Vec<EpisodeMsg>,
    /// Simulator states heard.
    pub states: u64,
    /// The newest step of any state heard.
    pub newest_step: u32,
    /// The simulator's states of episode 0, in arrival order, when the builder asked for
    /// them ([`crate::StackBuilder::keep_first_episode`]).
    pub first_episode: Vec<SimStateMsg>,
    /// Messages heard per key, every key of the swarm, when the builder asked for it
    /// ([`crate::StackBuilder::count_messages`]).
    pub message_counts: BTreeMap<String, u64>,
}

/// The subscriptions behind [`TapState`]; dropped with the stack.
pub struct Tap {
    state: Arc<Mutex<TapState>>,
    _subscribers: Vec<Subscriber<()>>,
}

impl Tap {
    pub(crate) fn start(
        session: &zenoh::Session,
        keys: &SwarmKeys,
        on_episode: Option<EpisodeCallback>,
        count_messages: bool,
        keep_first_episode: bool,
    ) -> zenoh::Result<Self> {
        let state = Arc::new(Mutex::new(TapState::default()));
        let mut subscribers = Vec::new();
        if count_messages {
            let s = state.clone();
            subscribers.push(
                session
                    .declare_subscriber(format!("hcswarm/{}/**", keys.swarm()))
                    .callback(move |sample| {
                        *s.lock()
                            .expect("not poisoned")
                            .message_counts
                            .entry(sample.key_expr().as_str().to_owned())
                            .or_default() += 1;
                    })
                    .wait()?,
            );
        }
        let s = state.clone();
        subscribers.push(
            session
                .declare_subscriber(keys.all_robots(RobotTopic::Status))
                .callback(move |sample| {
                    if let Ok(msg) = StatusMsg::from_bytes(&sample.payload().to_bytes()) {
                        let mut s = s.lock().expect("not poisoned");
                        *s.status_counts.entry(msg.robot.clone()).or_default() += 1;
                        s.statuses.insert(msg.robot.clone(), msg);
                    }
                })
                .wait()?,
        );
        let s = state.clone();
        subscribers.push(
            session
                .declare_subscriber(keys.sim("state")?)
                .callback(move |sample| {
                    if let Ok(msg) = SimStateMsg::from_bytes(&sample.payload().to_bytes()) {
                        let mut s = s.lock().expect("not poisoned");
                        s.states += 1;
                        s.newest_step = s.newest_step.max(msg.step);
                        if keep_first_episode && msg.episode == 0 {
                            s.first_episode.push(msg);
                        }
                    }
                })
                .wait()?,
        );
        let s = state.clone();
        subscribers.push(
            session
                .declare_subscriber(keys.sim("episode")?)
                .callback(move |sample| {
                    if let Ok(msg) = EpisodeMsg::from_bytes(&sample.payload().to_bytes()) {
                        if let Some(callback) = &on_episode {
                            callback(&msg);
                        }
                        s.lock().expect("not poisoned").episodes.push(msg);
                    }
                })
                .wait()?,
        );
        Ok(Self {
            state,
            _subscribers: subscribers,
        })
    }

    /// Reads what the tap has heard so far.
    pub fn with<R>(&self, read: impl FnOnce(&TapState) -> R) -> R {
        read(&self.state.lock().expect("not poisoned"))
    }

    /// A copy of what the tap has heard so far.
    pub fn snapshot(&self) -> TapState {
        self.with(Clone::clone)
    }

    /// Waits until `condition` holds of what the tap heard, at most `within`; whether it did.
    pub fn wait_for(&self, within: Duration, mut condition: impl FnMut(&TapState) -> bool) -> bool {
        hcswarm_transport::loopback::wait_until(within, || self.with(&mut condition))
    }
}
