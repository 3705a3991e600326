//! Per-stage latency of the control loop, in HDR histograms (1 us to 60 s, 3 digits).

use hcswarm_core::StageLatency;
use hdrhistogram::Histogram;
use std::time::Duration;

/// A stage of the control loop.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// From the percept's stamp (when it was sensed) to the runtime taking it.
    Sense,
    /// From publishing the observation to receiving the action that answers it.
    Policy,
    /// The safety filter call.
    Filter,
    /// Handing the wheel speeds to the adapter.
    Actuate,
    /// From taking the percept to the wheels, inside the runtime.
    Loop,
    /// From the percept's stamp to the wheels: sense to wheels.
    Total,
}

impl Stage {
    /// Every stage, in loop order.
    pub const ALL: [Stage; 6] = [
        Stage::Sense,
        Stage::Policy,
        Stage::Filter,
        Stage::Actuate,
        Stage::Loop,
        Stage::Total,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Stage::Sense => "sense",
            Stage::Policy => "policy",
            Stage::Filter => "filter",
            Stage::Actuate => "actuate",
            Stage::Loop => "loop",
            Stage::Total => "total",
        }
    }
}

/// Significant figures the stage histograms keep: values within 1 %, which is finer than a
/// VM's wake-up jitter. Three figures cost 7x the memory (about 0.8 MiB per robot for the six
/// stages, most of a robot's resident share at 1000 robots) and 7x the time of every quantile a
/// status reads.
pub const SIGNIFICANT_FIGURES: u8 = 2;

/// One histogram per stage, in microseconds.
#[derive(Clone, Debug)]
pub struct Latencies {
    histograms: Vec<Histogram<u64>>,
}

impl Default for Latencies {
    fn default() -> Self {
        Self::new()
    }
}

impl Latencies {
    pub fn new() -> Self {
        Self {
            histograms: Stage::ALL
                .iter()
                .map(|_| {
                    Histogram::new_with_bounds(1, 60_000_000, SIGNIFICANT_FIGURES)
                        .expect("valid bounds")
                })
                .collect(),
        }
    }

    pub fn record(&mut self, stage: Stage, d: Duration) {
        self.record_ns(stage, d.as_nanos() as u64);
    }

    /// Records `ns` nanoseconds (saturating at the histogram's bounds).
    pub fn record_ns(&mut self, stage: Stage, ns: u64) {
        let us = (ns / 1000).clamp(1, 60_000_000);
        self.histograms[stage as usize].saturating_record(us);
    }

    /// The histogram of `stage`, microseconds.
    pub fn histogram(&self, stage: Stage) -> &Histogram<u64> {
        &self.histograms[stage as usize]
    }

    /// p50, p99 and max of every stage that saw a sample.
    pub fn summary(&self) -> Vec<StageLatency> {
        Stage::ALL
            .iter()
            .zip(&self.histograms)
            .filter(|(_, h)| !h.is_empty())
            .map(|(stage, h)| StageLatency {
                stage: stage.name().to_owned(),
                count: h.len(),
                p50_us: h.value_at_quantile(0.5) as f32,
                p99_us: h.value_at_quantile(0.99) as f32,
                max_us: h.max() as f32,
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_of_recorded_latencies() {
        let mut l = Latencies::new();
        for k in 1..=100u64 {
            l.record(Stage::Policy, Duration::from_micros(k * 10));
        }
        l.record_ns(Stage::Total, 0);
        let s = l.summary();
        assert_eq!(s.len(), 2, "stages without samples are left out");
        let policy = &s[0];
        assert_eq!((policy.stage.as_str(), policy.count), ("policy", 100));
        // Within the histograms' 1 %.
        assert!((policy.p50_us - 500.0).abs() <= 5.0, "{policy:?}");
        assert!((policy.p99_us - 990.0).abs() <= 9.9, "{policy:?}");
        assert!((policy.max_us - 1000.0).abs() <= 10.0, "{policy:?}");
        assert_eq!(s[1].p50_us, 1.0, "zero is recorded as the smallest bucket");
    }
}
