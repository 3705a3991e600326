//! Evaluation figures over episodes, as the paper reports them.

use crate::batch::EpisodeInfo;
use serde::{Deserialize, Serialize};

/// Steps to complete (mean and standard error; a timed-out episode counts at the limit),
/// success rate and collisions over a set of episodes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeStats {
    pub episodes: usize,
    pub steps_mean: f64,
    pub steps_std_error: f64,
    pub success_rate: f64,
    pub collisions_mean: f64,
    pub return_mean: f64,
    /// Metres each robot travelled per episode, mean over episodes (absent in reports made
    /// before it was measured: 0).
    #[serde(default)]
    pub distance_per_robot_mean: f64,
}

impl EpisodeStats {
    pub fn from_episodes(infos: &[EpisodeInfo]) -> Self {
        let n = infos.len();
        if n == 0 {
            return Self::default();
        }
        let nf = n as f64;
        let steps_mean = infos.iter().map(|i| i.steps as f64).sum::<f64>() / nf;
        let var = if n > 1 {
            infos
                .iter()
                .map(|i| (i.steps as f64 - steps_mean).powi(2))
                .sum::<f64>()
                / (nf - 1.0)
        } else {
            0.0
        };
        Self {
            episodes: n,
            steps_mean,
            steps_std_error: (var / nf).sqrt(),
            success_rate: infos.iter().filter(|i| i.success).count() as f64 / nf,
            collisions_mean: infos.iter().map(|i| i.collisions as f64).sum::<f64>() / nf,
            return_mean: infos.iter().map(|i| i.episode_return as f64).sum::<f64>() / nf,
            distance_per_robot_mean: infos
                .iter()
                .map(|i| f64::from(i.distance_per_robot))
                .sum::<f64>()
                / nf,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_standard_error() {
        let info = |steps, success| EpisodeInfo {
            steps,
            success,
            collisions: 1,
            episode_return: 2.0,
            distance_per_robot: steps as f32 / 100.0,
        };
        let s = EpisodeStats::from_episodes(&[info(100, true), info(200, true), info(500, false)]);
        assert_eq!(s.episodes, 3);
        assert!((s.steps_mean - 266.666).abs() < 1e-2);
        // Sample std 208.17; standard error 208.17 / sqrt(3).
        assert!((s.steps_std_error - 120.185).abs() < 1e-2);
        assert!((s.success_rate - 2.0 / 3.0).abs() < 1e-9);
        assert!((s.distance_per_robot_mean - 8.0 / 3.0).abs() < 1e-6);
        assert_eq!(EpisodeStats::from_episodes(&[]).episodes, 0);
    }
}
