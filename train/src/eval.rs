//! A checkpoint as a team policy, for the simulator's deterministic evaluation
//! (`hcswarm_sim::eval`).

use crate::checkpoint::Checkpoint;
use crate::trainer::ActingNets;
use hcswarm_core::ObservationHistory;
use hcswarm_sim::{PolicyInput, TeamPolicy};

/// A checkpoint's networks acting deterministically (the mean action), all robots in one
/// batch, with each robot's history kept by the policy server's rule (HC-MARL).
pub struct CheckpointPolicy {
    nets: ActingNets,
    obs_dim: usize,
    history: usize,
    histories: Vec<ObservationHistory>,
    episode: u64,
    step: u64,
}

impl CheckpointPolicy {
    pub fn new(ckpt: &Checkpoint) -> Self {
        let nets = ckpt.acting();
        let c = &ckpt.config;
        Self {
            obs_dim: hcswarm_core::observation_size(c.task),
            history: nets.consensus.as_ref().map_or(0, |k| k.config.history()),
            nets,
            histories: Vec::new(),
            episode: 0,
            step: 0,
        }
    }
}

impl TeamPolicy for CheckpointPolicy {
    fn reset(&mut self, n_agents: usize) {
        self.histories = vec![ObservationHistory::new(); n_agents];
        self.episode += 1;
        self.step = 0;
    }

    fn act(&mut self, input: &PolicyInput<'_>, actions: &mut [[f32; 2]]) {
        let (n, d, h) = (actions.len(), self.obs_dim, self.history);
        if self.histories.len() != n {
            self.reset(n);
        }
        let mut flat = Vec::with_capacity(n * h * d);
        if h > 0 {
            for (i, history) in self.histories.iter_mut().enumerate() {
                history.push(
                    self.episode,
                    self.step,
                    &input.observations[i * d..(i + 1) * d],
                    h,
                );
                history.extend_into(&mut flat);
            }
        }
        self.step += 1;
        let acted = self.nets.act(input.observations, &flat, n, n);
        for (a, v) in actions.iter_mut().zip(acted.means.chunks_exact(2)) {
            *a = [v[0], v[1]];
        }
    }
}
