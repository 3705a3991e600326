//! The rollout buffer: one update's worth of batched transitions, and generalised advantage
//! estimation with time-limit truncation treated as non-terminal.

/// Transitions of `envs` environments of `agents` robots over `steps` steps, time-major
/// (`[T, B, ...]`), in flat arrays reused across updates.
#[derive(Clone, Debug)]
pub struct Rollout {
    pub steps: usize,
    pub envs: usize,
    pub agents: usize,
    pub obs_dim: usize,
    pub state_dim: usize,
    /// `[T, B, N, obs_dim]`
    pub obs: Vec<f32>,
    /// `[T, B, N, 2]` sampled (unclipped) actions.
    pub actions: Vec<f32>,
    /// `[T, B, N]` log-probabilities of the sampled actions.
    pub log_probs: Vec<f32>,
    /// `[T, B, state_dim]`
    pub states: Vec<f32>,
    /// `[T, B]` critic outputs (normalised units) at collection.
    pub value_preds: Vec<f32>,
    /// `[T, B]` the same, in return units.
    pub values: Vec<f32>,
    /// `[T, B]` team rewards.
    pub rewards: Vec<f32>,
    /// `[T, B]` how the step ended its episode.
    pub ends: Vec<StepEnd>,
    /// `[B]` values of the states after the last step (return units).
    pub last_values: Vec<f32>,
    /// `[T, B]` advantages, filled by [`Rollout::compute_advantages`].
    pub advantages: Vec<f32>,
    /// `[T, B]` returns (advantage + value), filled by [`Rollout::compute_advantages`].
    pub returns: Vec<f32>,
    /// Rows of history per robot (HC-MARL; 0 otherwise).
    pub history: usize,
    /// Consensus layers (HC-MARL; 0 otherwise).
    pub layers: usize,
    /// `[T, B, N, H, obs_dim]` each robot's history, row 0 newest (HC-MARL).
    pub histories: Vec<f32>,
    /// `[T, B, N, L]` the class of each layer each robot acted on (HC-MARL).
    pub classes: Vec<u8>,
}

/// How a step left its episode.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum StepEnd {
    /// The episode goes on.
    #[default]
    Continues,
    /// The task was completed: the value after it is zero.
    Terminated,
    /// The time limit cut the episode: bootstrap from the value of its last state.
    Truncated { bootstrap: f32 },
}

impl Rollout {
    /// A buffer; `consensus` is `(history rows, layers)` for HC-MARL.
    pub fn new(
        steps: usize,
        envs: usize,
        agents: usize,
        obs_dim: usize,
        state_dim: usize,
        consensus: Option<(usize, usize)>,
    ) -> Self {
        let tb = steps * envs;
        let (history, layers) = consensus.unwrap_or((0, 0));
        Self {
            history,
            layers,
            histories: vec![0.0; tb * agents * history * obs_dim],
            classes: vec![0; tb * agents * layers],
            steps,
            envs,
            agents,
            obs_dim,
            state_dim,
            obs: vec![0.0; tb * agents * obs_dim],
            actions: vec![0.0; tb * agents * 2],
            log_probs: vec![0.0; tb * agents],
            states: vec![0.0; tb * state_dim],
            value_preds: vec![0.0; tb],
            values: vec![0.0; tb],
            rewards: vec![0.0; tb],
            ends: vec![StepEnd::Continues; tb],
            last_values: vec![0.0; envs],
            advantages: vec![0.0; tb],
            returns: vec![0.0; tb],
        }
    }

    /// Env-steps held.
    pub fn len(&self) -> usize {
        self.steps * self.envs
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// GAE(gamma, lambda) per environment, backwards in time. A terminated step bootstraps
    /// from zero, a truncated one from the value of its final state; neither lets the
    /// advantage of the next episode leak back.
    pub fn compute_advantages(&mut self, gamma: f32, lambda: f32) {
        let (t_len, b_len) = (self.steps, self.envs);
        for b in 0..b_len {
            let mut gae = 0.0f32;
            for t in (0..t_len).rev() {
                let i = t * b_len + b;
                let (next_value, continues) = match self.ends[i] {
                    StepEnd::Terminated => (0.0, 0.0),
                    StepEnd::Truncated { bootstrap } => (bootstrap, 0.0),
                    StepEnd::Continues if t + 1 == t_len => (self.last_values[b], 1.0),
                    StepEnd::Continues => (self.values[i + b_len], 1.0),
                };
                let delta = self.rewards[i] + gamma * next_value - self.values[i];
                gae = delta + gamma * lambda * continues * gae;
                self.advantages[i] = gae;
                self.returns[i] = gae + self.values[i];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rollout(rewards: &[f32], values: &[f32], ends: &[StepEnd], last: f32) -> Rollout {
        let mut r = Rollout::new(rewards.len(), 1, 1, 1, 1, None);
        r.rewards.copy_from_slice(rewards);
        r.values.copy_from_slice(values);
        r.ends.copy_from_slice(ends);
        r.last_values[0] = last;
        r
    }

    #[test]
    fn lambda_one_gives_discounted_returns_with_bootstrap() {
        let mut r = rollout(
            &[1.0, 1.0, 1.0],
            &[0.5, 0.5, 0.5],
            &[StepEnd::Continues; 3],
            2.0,
        );
        r.compute_advantages(0.9, 1.0);
        let g2 = 1.0 + 0.9 * 2.0;
        let g1 = 1.0 + 0.9 * g2;
        let g0 = 1.0 + 0.9 * g1;
        for (got, want) in r.returns.iter().zip([g0, g1, g2]) {
            assert!((got - want).abs() < 1e-5, "{got} vs {want}");
        }
        assert!((r.advantages[0] - (g0 - 0.5)).abs() < 1e-5);
    }

    #[test]
    fn lambda_zero_is_one_step_td() {
        let mut r = rollout(&[1.0, 2.0], &[0.3, 0.7], &[StepEnd::Continues; 2], 1.5);
        r.compute_advantages(0.9, 0.0);
        assert!((r.advantages[0] - (1.0 + 0.9 * 0.7 - 0.3)).abs() < 1e-6);
        assert!((r.advantages[1] - (2.0 + 0.9 * 1.5 - 0.7)).abs() < 1e-6);
    }

    #[test]
    fn termination_stops_bootstrap_and_truncation_bootstraps_from_final_state() {
        let ends = [
            StepEnd::Terminated,
            StepEnd::Continues,
            StepEnd::Truncated { bootstrap: 4.0 },
        ];
        let mut r = rollout(&[1.0, 0.0, 0.0], &[9.0, 1.0, 1.0], &ends, 100.0);
        r.compute_advantages(0.5, 1.0);
        // Step 0 ends its episode: nothing of the next one (values 1, 100) flows back.
        assert!((r.returns[0] - 1.0).abs() < 1e-6);
        // Step 2 was cut by the limit: bootstrap 4, not the next episode's 100.
        assert!((r.returns[2] - 0.5 * 4.0).abs() < 1e-6);
        assert!((r.returns[1] - 0.5 * 2.0).abs() < 1e-6);
    }
}
