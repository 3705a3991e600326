//! The runtime's Prometheus metrics, served as text on `http://<metrics_addr>/metrics` when
//! [`crate::RuntimeConfig::metrics_addr`] is set: per-stage latency histograms and the
//! counters of [`crate::RuntimeReport`], every series labelled with the robot id.

use crate::latency::Stage;
use prometheus_client::encoding::text::encode;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;
use std::net::SocketAddr;
use std::sync::Arc;

type StageLabel = Vec<(&'static str, &'static str)>;

/// Every metric of one runtime, registered once.
pub struct RuntimeMetrics {
    registry: Registry,
    /// One histogram per stage, in `Stage` order, resolved from the family once.
    stage_seconds: Vec<Histogram>,
    pub ticks: Counter,
    pub stopped_ticks: Counter,
    pub sense_failures: Counter,
    pub interventions: Counter,
    pub late_actions: Counter,
    pub dropped: Counter,
    pub refused_percepts: Counter,
    pub refused_actions: Counter,
    /// 1 while the robot is held stopped, 0 while it drives.
    pub stopped: Gauge,
}

impl RuntimeMetrics {
    pub fn new(robot: &str) -> Self {
        let mut registry = Registry::with_prefix_and_labels(
            "hcswarm_runtime",
            [("robot".into(), robot.to_owned().into())].into_iter(),
        );
        let stage_seconds = Family::<StageLabel, Histogram>::new_with_constructor(|| {
            // 20 us to about 5 s.
            Histogram::new(exponential_buckets(20e-6, 2.0, 19))
        });
        registry.register(
            "stage_seconds",
            "Latency of each stage of the control loop (sense, policy, filter, actuate, loop, total)",
            stage_seconds.clone(),
        );
        let stage_seconds = Stage::ALL
            .iter()
            .map(|s| {
                stage_seconds
                    .get_or_create(&vec![("stage", s.name())])
                    .clone()
            })
            .collect();
        let counter = |registry: &mut Registry, name: &str, help: &str| {
            let c = Counter::default();
            registry.register(name, help, c.clone());
            c
        };
        let ticks = counter(&mut registry, "ticks", "Ticks run on a fresh percept");
        let stopped_ticks = counter(
            &mut registry,
            "stopped_ticks",
            "Ticks on which the runtime stopped the robot",
        );
        let sense_failures = counter(
            &mut registry,
            "sense_failures",
            "Times the robot was held stopped without fresh sensing or with its link down",
        );
        let interventions = counter(
            &mut registry,
            "interventions",
            "Ticks on which the safety filter changed the policy's command",
        );
        let late_actions = counter(
            &mut registry,
            "late_actions",
            "Actions that came after their deadline",
        );
        let dropped = counter(
            &mut registry,
            "dropped",
            "Messages dropped as malformed or of another wire version",
        );
        let refused_percepts = counter(
            &mut registry,
            "refused_percepts",
            "Percepts refused whole for a NaN, infinite or non-unit-rotation component",
        );
        let refused_actions = counter(
            &mut registry,
            "refused_actions",
            "Actions refused whole for a NaN or infinite component",
        );
        let stopped = Gauge::default();
        registry.register(
            "stopped",
            "1 while the robot is held stopped",
            stopped.clone(),
        );
        Self {
            registry,
            stage_seconds,
            ticks,
            stopped_ticks,
            sense_failures,
            interventions,
            late_actions,
            dropped,
            refused_percepts,
            refused_actions,
            stopped,
        }
    }

    /// Records `ns` nanoseconds for `stage`.
    pub fn observe(&self, stage: Stage, ns: u64) {
        self.stage_seconds[stage as usize].observe(ns as f64 * 1e-9);
    }

    /// The text exposition format.
    pub fn encode(&self) -> String {
        let mut out = String::new();
        encode(&mut out, &self.registry).expect("writing to a String cannot fail");
        out
    }
}

/// Serves `metrics` on `addr` from a thread of its own until `shutdown` is dropped; returns
/// the bound address.
pub(crate) fn serve(
    metrics: Arc<RuntimeMetrics>,
    addr: SocketAddr,
) -> std::io::Result<(SocketAddr, tokio::sync::oneshot::Sender<()>)> {
    let listener = std::net::TcpListener::bind(addr)?;
    listener.set_nonblocking(true)?;
    let bound = listener.local_addr()?;
    let (shutdown, stopped) = tokio::sync::oneshot::channel::<()>();
    std::thread::Builder::new()
        .name("runtime-metrics".into())
        .spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .expect("a metrics runtime");
            rt.block_on(async move {
                let listener = match tokio::net::TcpListener::from_std(listener) {
                    Ok(l) => l,
                    Err(e) => return tracing::warn!("metrics listener: {e}"),
                };
                let app = axum::Router::new().route(
                    "/metrics",
                    axum::routing::get(move || {
                        let text = metrics.encode();
                        async move {
                            (
                                [(
                                    axum::http::header::CONTENT_TYPE,
                                    "text/plain; version=0.0.4; charset=utf-8",
                                )],
                                text,
                            )
                        }
                    }),
                );
                let served = axum::serve(listener, app).with_graceful_shutdown(async move {
                    let _ = stopped.await;
                });
                if let Err(e) = served.await {
                    tracing::warn!("metrics server: {e}");
                }
            });
        })?;
    Ok((bound, shutdown))
}
