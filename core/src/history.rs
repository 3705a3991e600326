//! The history rule every consumer of a consensus model shares: the last H observations of a
//! robot, newest first, restarted (padded with copies of the first observation) when a new
//! episode begins or the sequence number goes backwards.

use std::collections::VecDeque;

/// One robot's recent observations.
#[derive(Clone, Debug, Default)]
pub struct ObservationHistory {
    episode: u64,
    last_seq: u64,
    /// Newest first; exactly H rows once started.
    rows: VecDeque<Vec<f32>>,
}

impl ObservationHistory {
    /// An empty history; the first [`ObservationHistory::push`] fills it.
    pub fn new() -> Self {
        Self::default()
    }

    /// Records `obs` (observation `seq` of `episode`), keeping `h` rows.
    pub fn push(&mut self, episode: u64, seq: u64, obs: &[f32], h: usize) {
        let restart = episode != self.episode || seq < self.last_seq || self.rows.len() != h;
        if restart {
            self.rows.clear();
            self.rows.extend((0..h).map(|_| obs.to_vec()));
        } else {
            let mut row = self.rows.pop_back().expect("h >= 1 rows");
            row.clear();
            row.extend_from_slice(obs);
            self.rows.push_front(row);
        }
        self.episode = episode;
        self.last_seq = seq;
    }

    /// Appends the rows, newest first, to `out` (`[H, obs_dim]` row-major).
    pub fn extend_into(&self, out: &mut Vec<f32>) {
        for row in &self.rows {
            out.extend_from_slice(row);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat(h: &ObservationHistory) -> Vec<f32> {
        let mut out = Vec::new();
        h.extend_into(&mut out);
        out
    }

    #[test]
    fn pads_with_the_first_observation_then_shifts_and_restarts() {
        let mut h = ObservationHistory::new();
        h.push(1, 0, &[1.0], 3);
        assert_eq!(flat(&h), [1.0, 1.0, 1.0]);
        h.push(1, 1, &[2.0], 3);
        h.push(1, 2, &[3.0], 3);
        h.push(1, 3, &[4.0], 3);
        assert_eq!(flat(&h), [4.0, 3.0, 2.0]);
        h.push(2, 0, &[9.0], 3);
        assert_eq!(flat(&h), [9.0, 9.0, 9.0], "a new episode restarts");
        h.push(2, 5, &[8.0], 3);
        h.push(2, 4, &[7.0], 3);
        assert_eq!(
            flat(&h),
            [7.0, 7.0, 7.0],
            "a sequence number going back restarts"
        );
    }
}
