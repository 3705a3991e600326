//! Running normalisation of value targets (MAPPO's `ValueNorm`): the critic learns returns in
//! units of their running standard deviation around their running mean.

use serde::{Deserialize, Serialize};

/// Debiased exponential running mean and mean square of the value targets.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValueNorm {
    /// Weight of the past per update.
    pub beta: f64,
    mean: f64,
    mean_sq: f64,
    debias: f64,
    enabled: bool,
}

/// Lower bound of the variance, so constant returns do not divide by zero.
const MIN_VARIANCE: f64 = 1e-2;

impl ValueNorm {
    /// A normaliser that is the identity until the first [`ValueNorm::update`]; with
    /// `enabled` false it stays the identity.
    pub fn new(enabled: bool) -> Self {
        Self {
            beta: 0.999,
            mean: 0.0,
            mean_sq: 0.0,
            debias: 0.0,
            enabled,
        }
    }

    /// Folds a batch of targets into the running statistics.
    pub fn update(&mut self, values: &[f32]) {
        if !self.enabled || values.is_empty() {
            return;
        }
        let n = values.len() as f64;
        let mean = values.iter().map(|&v| v as f64).sum::<f64>() / n;
        let mean_sq = values.iter().map(|&v| (v as f64).powi(2)).sum::<f64>() / n;
        self.mean = self.beta * self.mean + (1.0 - self.beta) * mean;
        self.mean_sq = self.beta * self.mean_sq + (1.0 - self.beta) * mean_sq;
        self.debias = self.beta * self.debias + (1.0 - self.beta);
    }

    /// The running mean and standard deviation.
    pub fn stats(&self) -> (f64, f64) {
        if !self.enabled || self.debias == 0.0 {
            return (0.0, 1.0);
        }
        let mean = self.mean / self.debias;
        let var = (self.mean_sq / self.debias - mean * mean).max(MIN_VARIANCE);
        (mean, var.sqrt())
    }

    pub fn normalize(&self, v: f32) -> f32 {
        let (mean, std) = self.stats();
        ((v as f64 - mean) / std) as f32
    }

    pub fn denormalize(&self, v: f32) -> f32 {
        let (mean, std) = self.stats();
        (v as f64 * std + mean) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalises_to_zero_mean_unit_std_and_back() {
        let mut norm = ValueNorm::new(true);
        let values: Vec<f32> = (0..1000).map(|i| 5.0 + (i % 10) as f32).collect();
        norm.update(&values);
        let (mean, std) = norm.stats();
        assert!((mean - 9.5).abs() < 1e-9, "{mean}");
        assert!((std - 8.25f64.sqrt()).abs() < 1e-9, "{std}");
        let x = 12.0;
        assert!((norm.denormalize(norm.normalize(x)) - x).abs() < 1e-5);
        assert!(norm.normalize(9.5).abs() < 1e-6);
    }

    #[test]
    fn disabled_is_identity() {
        let mut norm = ValueNorm::new(false);
        norm.update(&[100.0, 200.0]);
        assert_eq!(norm.normalize(3.0), 3.0);
        assert_eq!(norm.denormalize(3.0), 3.0);
    }

    #[test]
    fn constant_targets_keep_a_floor_on_the_variance() {
        let mut norm = ValueNorm::new(true);
        norm.update(&[4.0; 64]);
        let (_, std) = norm.stats();
        assert!((std - MIN_VARIANCE.sqrt()).abs() < 1e-12);
        assert!(norm.normalize(4.0).abs() < 1e-6);
    }
}
