//! The batched environment for training: B environments of N robots in flat arrays.

use crate::env::{Env, StepOutcome};
use crate::safe::{FilterCounts, TeamFilter};
use hcswarm_core::{Percept, observation_size};
use hcswarm_safety::SafetyConfig;
use hcswarm_task::TaskConfig;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Summary of a finished episode.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeInfo {
    /// Control steps the episode lasted ("steps to complete"; the limit when truncated).
    pub steps: u32,
    /// Whether the task was completed.
    pub success: bool,
    /// Robot-robot and robot-obstacle collisions over the episode.
    pub collisions: u32,
    /// Sum of the team reward.
    pub episode_return: f32,
    /// Metres each robot travelled, averaged over the team.
    #[serde(default)]
    pub distance_per_robot: f32,
}

/// One environment's share of a batched step: the environment, its actions, then its
/// `obs`, `state`, `final_obs`, `final_state`, outcome and episode-info slots.
type StepItem<'a> = (
    (
        (
            (
                (((&'a mut Env, &'a [f32]), &'a mut [f32]), &'a mut [f32]),
                &'a mut [f32],
            ),
            &'a mut [f32],
        ),
        &'a mut StepOutcome,
    ),
    &'a mut Option<EpisodeInfo>,
);

/// One environment's share of the in-loop filtering: the environment, its team filter and
/// percept scratch, its actions and the slot for the filtered ones.
type FilterItem<'a> = (
    ((&'a Env, &'a mut TeamFilter), &'a mut Vec<Percept>),
    (&'a [f32], &'a mut [f32]),
);

/// Environments stepped at or above this batch size run on rayon's pool.
const PARALLEL_MIN_BATCH: usize = 128;

/// `B` environments of one task stepped together, with automatic reset.
///
/// Arrays are row-major: `obs` is `[B, N, obs_dim]`, `state` `[B, state_dim]`, actions
/// `[B, N, 2]`. After [`BatchedEnv::step`], an environment whose episode ended has been
/// reset: `obs` and `state` hold the first observation of its next episode, while
/// `final_obs` / `final_state` hold the last one of the finished episode (for bootstrapping
/// truncated episodes) and `episode_info` its summary.
pub struct BatchedEnv {
    config: TaskConfig,
    envs: Vec<Env>,
    obs_dim: usize,
    state_dim: usize,
    obs: Vec<f32>,
    state: Vec<f32>,
    final_obs: Vec<f32>,
    final_state: Vec<f32>,
    outcomes: Vec<StepOutcome>,
    infos: Vec<Option<EpisodeInfo>>,
    safety: Option<InLoopFilter>,
}

/// Each environment's team filter with its scratch, for training through the filter.
struct InLoopFilter {
    filters: Vec<TeamFilter>,
    percepts: Vec<Vec<Percept>>,
    /// `[B, N, 2]` filtered actions.
    actions: Vec<f32>,
}

impl BatchedEnv {
    /// `batch` environments; environment `b` is seeded from `seed` and `b`, so a run is
    /// reproducible for a seed whatever the thread count.
    pub fn new(config: TaskConfig, batch: usize, seed: u64) -> Result<Self, crate::SimError> {
        if batch == 0 {
            return Err(crate::SimError::Config("batch must be at least 1".into()));
        }
        let envs = (0..batch)
            .map(|b| Env::new(config.clone(), env_seed(seed, b)))
            .collect::<Result<Vec<_>, _>>()?;
        let obs_dim = observation_size(config.task);
        let state_dim = envs[0].global_state_size();
        let n = config.n_agents;
        let mut this = Self {
            envs,
            obs_dim,
            state_dim,
            obs: vec![0.0; batch * n * obs_dim],
            state: vec![0.0; batch * state_dim],
            final_obs: vec![0.0; batch * n * obs_dim],
            final_state: vec![0.0; batch * state_dim],
            outcomes: vec![StepOutcome::default(); batch],
            infos: vec![None; batch],
            safety: None,
            config,
        };
        this.observe_all();
        Ok(this)
    }

    /// Passes every action through each robot's own safety filter before it reaches the
    /// wheels, as on the floor, so a policy trains as it will be deployed.
    pub fn with_safety(mut self, config: SafetyConfig) -> Self {
        let b = self.envs.len();
        let n = self.config.n_agents;
        self.safety = Some(InLoopFilter {
            filters: (0..b).map(|_| TeamFilter::new(config.clone())).collect(),
            percepts: vec![vec![Percept::default(); n]; b],
            actions: vec![0.0; b * n * 2],
        });
        self
    }

    /// What the in-loop filters did so far (`None` without them).
    pub fn filter_counts(&self) -> Option<FilterCounts> {
        self.safety.as_ref().map(|s| {
            let mut total = FilterCounts::default();
            for f in &s.filters {
                total.add(&f.counts);
            }
            total
        })
    }

    fn observe_all(&mut self) {
        let n = self.config.n_agents;
        for ((env, obs), state) in self
            .envs
            .iter_mut()
            .zip(self.obs.chunks_exact_mut(n * self.obs_dim))
            .zip(self.state.chunks_exact_mut(self.state_dim))
        {
            env.observe_into(obs);
            env.global_state_into(state);
        }
    }

    pub fn config(&self) -> &TaskConfig {
        &self.config
    }
    /// Sets every environment's prey flee speed ([`Env::set_prey_speed_fraction`]).
    pub fn set_prey_speed_fraction(&mut self, fraction: f32) -> Result<(), crate::SimError> {
        for env in &mut self.envs {
            env.set_prey_speed_fraction(fraction)?;
        }
        self.config.prey_speed_fraction = fraction;
        Ok(())
    }
    /// Sets every environment's share of in-sight prey starts
    /// ([`Env::set_prey_in_sight_share`]).
    pub fn set_prey_in_sight_share(&mut self, share: f32) -> Result<(), crate::SimError> {
        for env in &mut self.envs {
            env.set_prey_in_sight_share(share)?;
        }
        Ok(())
    }
    pub fn batch_size(&self) -> usize {
        self.envs.len()
    }
    pub fn n_agents(&self) -> usize {
        self.config.n_agents
    }
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    pub fn state_dim(&self) -> usize {
        self.state_dim
    }
    /// `[B, N, obs_dim]` observations.
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }
    /// `[B, state_dim]` global states.
    pub fn state(&self) -> &[f32] {
        &self.state
    }
    /// `[B, N, obs_dim]` last observations of episodes that ended on the latest step.
    pub fn final_obs(&self) -> &[f32] {
        &self.final_obs
    }
    /// `[B, state_dim]` last global states of episodes that ended on the latest step.
    pub fn final_state(&self) -> &[f32] {
        &self.final_state
    }
    /// Per environment, what the latest step produced.
    pub fn outcomes(&self) -> &[StepOutcome] {
        &self.outcomes
    }
    /// Per environment, the summary of an episode that ended on the latest step.
    pub fn episode_infos(&self) -> &[Option<EpisodeInfo>] {
        &self.infos
    }
    /// The environments themselves (for rendering and inspection).
    pub fn envs(&self) -> &[Env] {
        &self.envs
    }

    /// Starts every environment's next episode now, as if each had just ended (their
    /// streams go on): the Python package's reset after a cut episode.
    pub fn restart_all(&mut self) {
        for env in &mut self.envs {
            env.reset();
        }
        self.infos.iter_mut().for_each(|i| *i = None);
        self.observe_all();
    }

    /// Steps every environment with `actions` (`[B, N, 2]`, in [-1, 1]) and resets those
    /// whose episode ended.
    pub fn step(&mut self, actions: &[f32]) -> Result<(), crate::SimError> {
        let n = self.config.n_agents;
        let expected = self.envs.len() * n * 2;
        if actions.len() != expected {
            return Err(crate::SimError::ActionShape {
                expected,
                got: actions.len(),
            });
        }
        let (od, sd) = (n * self.obs_dim, self.state_dim);
        let parallel = self.envs.len() >= PARALLEL_MIN_BATCH;
        let chunk = self
            .envs
            .len()
            .div_ceil(2 * rayon::current_num_threads())
            .max(1);
        let actions: &[f32] = match &mut self.safety {
            None => actions,
            Some(s) => {
                let filter_one = |(((env, filter), percepts), (act, out)): FilterItem<'_>| {
                    for (i, p) in percepts.iter_mut().enumerate() {
                        env.percept_into(i, p);
                    }
                    out.copy_from_slice(act);
                    let (pairs, _) = out.as_chunks_mut::<2>();
                    filter.filter(env, percepts, pairs);
                };
                if parallel {
                    self.envs
                        .par_iter()
                        .zip(s.filters.par_iter_mut())
                        .zip(s.percepts.par_iter_mut())
                        .zip(
                            actions
                                .par_chunks(n * 2)
                                .zip(s.actions.par_chunks_mut(n * 2)),
                        )
                        .with_min_len(chunk)
                        .for_each(filter_one);
                } else {
                    self.envs
                        .iter()
                        .zip(s.filters.iter_mut())
                        .zip(s.percepts.iter_mut())
                        .zip(actions.chunks(n * 2).zip(s.actions.chunks_mut(n * 2)))
                        .for_each(filter_one);
                }
                &s.actions
            }
        };
        let step_one =
            |(((((((env, act), obs), state), fobs), fstate), outcome), info): StepItem<'_>| {
                let (act, _) = act.as_chunks::<2>();
                let out = env.step(act);
                *outcome = out;
                if out.terminated || out.truncated {
                    env.observe_into(fobs);
                    env.global_state_into(fstate);
                    *info = Some(EpisodeInfo {
                        steps: out.episode_step,
                        success: out.terminated,
                        collisions: env.episode_collisions(),
                        episode_return: env.episode_return(),
                        distance_per_robot: env.episode_distance_per_robot(),
                    });
                    env.reset();
                } else {
                    *info = None;
                }
                env.observe_into(obs);
                env.global_state_into(state);
            };
        if !parallel {
            // Small batches: thread hand-off costs more than the work.
            let work = self
                .envs
                .iter_mut()
                .zip(actions.chunks(n * 2))
                .zip(self.obs.chunks_mut(od))
                .zip(self.state.chunks_mut(sd))
                .zip(self.final_obs.chunks_mut(od))
                .zip(self.final_state.chunks_mut(sd))
                .zip(self.outcomes.iter_mut())
                .zip(self.infos.iter_mut());
            work.for_each(step_one);
            return Ok(());
        }
        let work = self
            .envs
            .par_iter_mut()
            .zip(actions.par_chunks(n * 2))
            .zip(self.obs.par_chunks_mut(od))
            .zip(self.state.par_chunks_mut(sd))
            .zip(self.final_obs.par_chunks_mut(od))
            .zip(self.final_state.par_chunks_mut(sd))
            .zip(self.outcomes.par_iter_mut())
            .zip(self.infos.par_iter_mut());
        // Two chunks per thread: enough to balance, few enough to keep hand-offs rare.
        work.with_min_len(chunk).for_each(step_one);
        Ok(())
    }
}

/// Seed of environment `index` of a batch seeded with `seed` (SplitMix64 of both).
pub fn env_seed(seed: u64, index: usize) -> u64 {
    let mut z = seed ^ (index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hcswarm_core::Task;

    fn rollout(seed: u64, batch: usize) -> Vec<f32> {
        let mut env = BatchedEnv::new(TaskConfig::new(Task::PredatorPrey, 5), batch, seed).unwrap();
        let mut trace = Vec::new();
        for t in 0..60 {
            let actions: Vec<f32> = (0..batch * 5 * 2)
                .map(|i| (((i * 7 + t * 13) % 17) as f32 / 8.0) - 1.0)
                .collect();
            env.step(&actions).unwrap();
            trace.extend_from_slice(env.obs());
            trace.extend(env.outcomes().iter().map(|o| o.reward));
        }
        trace
    }

    #[test]
    fn same_seed_same_trajectory_bit_for_bit() {
        // 160 environments take the parallel path (PARALLEL_MIN_BATCH = 128).
        const _: () = assert!(160 >= PARALLEL_MIN_BATCH);
        let a = rollout(42, 160);
        let b = rollout(42, 160);
        assert_eq!(a.len(), b.len());
        assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
        let c = rollout(43, 160);
        assert!(a.iter().zip(&c).any(|(x, y)| x.to_bits() != y.to_bits()));
        // Sequential (small batch) and parallel paths agree for the shared environments.
        let small = rollout(42, 1);
        let big = rollout(42, 160);
        let obs = 5 * observation_size(Task::PredatorPrey);
        let per_step_big = 160 * obs + 160;
        let per_step_small = obs + 1;
        for t in 0..60 {
            let s = &small[t * per_step_small..t * per_step_small + obs];
            let g = &big[t * per_step_big..t * per_step_big + obs];
            assert_eq!(s, g, "step {t}");
        }
    }

    #[test]
    fn auto_reset_reports_the_finished_episode() {
        let mut c = TaskConfig::new(Task::Rendezvous, 3);
        c.episode_limit = 10;
        let mut env = BatchedEnv::new(c, 4, 1).unwrap();
        let zeros = vec![0.0; 4 * 3 * 2];
        for _ in 0..9 {
            env.step(&zeros).unwrap();
            assert!(env.episode_infos().iter().all(Option::is_none));
        }
        let before = env.obs().to_vec();
        env.step(&zeros).unwrap();
        for info in env.episode_infos() {
            let info = info.expect("every episode hit the limit");
            assert_eq!(info.steps, 10);
            assert!(!info.success);
        }
        assert!(env.outcomes().iter().all(|o| o.truncated));
        // The final observation is the old episode's; the current one is a fresh start.
        assert_eq!(env.final_obs(), &before[..]);
        assert_ne!(env.obs(), &before[..]);
    }

    #[test]
    fn the_filter_in_the_loop_changes_dangerous_actions_only() {
        let config = TaskConfig::new(Task::Rendezvous, 5);
        let safety = crate::safety_config(&config);
        let mut plain = BatchedEnv::new(config.clone(), 4, 5).unwrap();
        let mut safe = BatchedEnv::new(config, 4, 5).unwrap().with_safety(safety);
        let (mut contacts_plain, mut contacts_safe) = (0, 0);
        for _ in 0..300 {
            // Everyone full speed ahead: robots meet walls and each other.
            plain.step(&[1.0; 4 * 5 * 2]).unwrap();
            safe.step(&[1.0; 4 * 5 * 2]).unwrap();
            contacts_plain += plain
                .outcomes()
                .iter()
                .map(|o| o.contacts.robot_robot)
                .sum::<u32>();
            contacts_safe += safe
                .outcomes()
                .iter()
                .map(|o| o.contacts.robot_robot)
                .sum::<u32>();
        }
        let counts = safe.filter_counts().unwrap();
        assert_eq!(counts.ticks, 300 * 4 * 5);
        assert!(counts.interventions > 0 && counts.interventions < counts.ticks);
        assert!(plain.filter_counts().is_none());
        assert_eq!(
            contacts_safe, 0,
            "{contacts_plain} contacts without the filter"
        );
    }

    #[test]
    fn wrong_action_shape_is_an_error() {
        let mut env = BatchedEnv::new(TaskConfig::new(Task::Navigation, 3), 2, 0).unwrap();
        let err = env.step(&[0.0; 5]).unwrap_err();
        assert!(err.to_string().contains("12"), "{err}");
    }
}
