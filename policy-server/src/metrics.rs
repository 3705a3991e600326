//! Prometheus metrics of the policy server.

use prometheus_client::encoding::text::encode;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;

/// Labels of the drop counter.
pub type ReasonLabel = Vec<(String, String)>;

/// Why an observation was dropped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DropReason {
    /// The payload is not an observation message.
    Malformed,
    /// The payload has another wire version.
    WireVersion,
    /// Task, layout or size differ from the active bundle's, or the robot id from the key's.
    Mismatch,
    /// No bundle is active.
    NoBundle,
    /// Inference failed (the robot's runtime stops for want of an action).
    InferenceError,
    /// An older observation of a robot that sent a newer one before it was answered: it
    /// entered the robot's history, only the newest is answered.
    Superseded,
    /// A robot's slot was full ([`crate::SLOT_DEPTH`]): its oldest was dropped.
    Overflow,
    /// [`crate::MAX_ROBOTS`] robots were already waiting.
    TooManyRobots,
    /// A bundle with one actor per agent index and a robot without an index among them.
    UnknownAgent,
    /// The bundle's action was NaN or infinite (the robot gets no answer and stops).
    NonFinite,
}

impl DropReason {
    /// Every reason, in declaration order.
    pub const ALL: [DropReason; 10] = [
        DropReason::Malformed,
        DropReason::WireVersion,
        DropReason::Mismatch,
        DropReason::NoBundle,
        DropReason::InferenceError,
        DropReason::Superseded,
        DropReason::Overflow,
        DropReason::TooManyRobots,
        DropReason::UnknownAgent,
        DropReason::NonFinite,
    ];

    /// The reason's label in the `dropped` metric.
    pub fn label(self) -> &'static str {
        match self {
            DropReason::Malformed => "malformed",
            DropReason::WireVersion => "wire_version",
            DropReason::Mismatch => "mismatch",
            DropReason::NoBundle => "no_bundle",
            DropReason::InferenceError => "inference_error",
            DropReason::Superseded => "superseded",
            DropReason::Overflow => "overflow",
            DropReason::TooManyRobots => "too_many_robots",
            DropReason::UnknownAgent => "unknown_agent",
            DropReason::NonFinite => "non_finite",
        }
    }
}

/// A hop of an observation through the server, timed by [`Metrics::hop`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Hop {
    /// The robot's publish stamp to the subscriber callback (the two clocks of one host, or
    /// of hosts synchronised by NTP/PTP: skew shows here).
    Wire,
    /// Callback to the worker taking it off the queue.
    Queue,
    /// Dequeue to the start of the batch's inference (history, batching).
    Prepare,
    /// Consensus and actor of the batch.
    Inference,
    /// End of inference to the action handed to Zenoh.
    Publish,
}

impl Hop {
    /// Every hop, in the order an observation passes them.
    pub const ALL: [Hop; 5] = [
        Hop::Wire,
        Hop::Queue,
        Hop::Prepare,
        Hop::Inference,
        Hop::Publish,
    ];

    fn label(self) -> &'static str {
        match self {
            Hop::Wire => "wire",
            Hop::Queue => "queue",
            Hop::Prepare => "prepare",
            Hop::Inference => "inference",
            Hop::Publish => "publish",
        }
    }
}

/// Every metric, registered once.
pub struct Metrics {
    registry: Registry,
    pub observations: Counter,
    pub actions: Counter,
    dropped: Family<ReasonLabel, Counter>,
    /// Per-hop latency, resolved once per hop (no label lookup on the hot path).
    hops: [Histogram; 5],
    pub inference_seconds: Histogram,
    pub batch_size: Histogram,
    pub swaps: Counter,
    pub refusals: Counter,
    pub admin_requests: Counter,
    pub worker_panics: Counter,
}

impl Default for Metrics {
    fn default() -> Self {
        let mut registry = Registry::with_prefix("hcswarm_policy");
        let observations = Counter::default();
        let actions = Counter::default();
        let dropped = Family::<ReasonLabel, Counter>::default();
        let inference_seconds = Histogram::new(exponential_buckets(2e-6, 2.0, 20));
        let hop_family = Family::<ReasonLabel, Histogram>::new_with_constructor(|| {
            Histogram::new(exponential_buckets(1e-6, 2.0, 24))
        });
        let hops = Hop::ALL.map(|hop| {
            hop_family
                .get_or_create(&vec![("hop".to_owned(), hop.label().to_owned())])
                .clone()
        });
        let batch_size = Histogram::new(exponential_buckets(1.0, 2.0, 10));
        let swaps = Counter::default();
        let refusals = Counter::default();
        let admin_requests = Counter::default();
        let worker_panics = Counter::default();
        registry.register(
            "worker_panics",
            "Panics of the inference worker, caught (its batch unanswered)",
            worker_panics.clone(),
        );
        registry.register(
            "observations",
            "Observations received and decoded",
            observations.clone(),
        );
        registry.register("actions", "Actions published", actions.clone());
        registry.register(
            "dropped",
            "Observations dropped, by reason",
            dropped.clone(),
        );
        registry.register(
            "inference_seconds",
            "Time of one batched inference (consensus and actor)",
            inference_seconds.clone(),
        );
        registry.register(
            "hop_seconds",
            "Latency of each hop of an observation through the server: wire (robot's stamp to callback), queue, prepare, inference, publish",
            hop_family,
        );
        registry.register(
            "batch_size",
            "Robots per batched inference",
            batch_size.clone(),
        );
        registry.register(
            "swaps",
            "Active-bundle swaps (activations and rollbacks)",
            swaps.clone(),
        );
        registry.register(
            "refusals",
            "Uploads and activations refused",
            refusals.clone(),
        );
        registry.register(
            "admin_requests",
            "Admin API requests",
            admin_requests.clone(),
        );
        Self {
            registry,
            observations,
            actions,
            dropped,
            hops,
            inference_seconds,
            batch_size,
            swaps,
            refusals,
            admin_requests,
            worker_panics,
        }
    }
}

impl Metrics {
    /// Counts one dropped observation.
    pub fn drop_observation(&self, reason: DropReason) {
        self.dropped
            .get_or_create(&vec![("reason".to_owned(), reason.label().to_owned())])
            .inc();
    }

    /// Records `seconds` for `hop`.
    pub fn hop(&self, hop: Hop, seconds: f64) {
        self.hops[hop as usize].observe(seconds);
    }

    /// Observations dropped for `reason` so far.
    pub fn dropped(&self, reason: DropReason) -> u64 {
        self.dropped
            .get_or_create(&vec![("reason".to_owned(), reason.label().to_owned())])
            .get()
    }

    /// The Prometheus text exposition.
    pub fn render(&self) -> String {
        let mut out = String::new();
        encode(&mut out, &self.registry).expect("writing to a String cannot fail");
        out
    }
}
