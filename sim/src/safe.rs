//! Policies through the safety filter, as robots run on the floor: policy, then each
//! robot's own filter, then wheels.
//!
//! [`TeamFilter`] holds one [`SafetyFilter`] per robot and filters a team's actions from
//! the robots' percepts (measured poses, neighbours within sensing range); [`SafeTeam`]
//! wraps any [`TeamPolicy`] with it. The robot runtime composes the same way.

use crate::env::Env;
use crate::policy::{PolicyInput, TeamPolicy};
use hcswarm_core::{Percept, Vec2};
use hcswarm_safety::{Arena, NeighbourState, SafetyConfig, SafetyFilter, SafetyInput};
use serde::{Deserialize, Serialize};

/// What the filters did, summed over robots and ticks.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct FilterCounts {
    /// Robot-ticks filtered.
    pub ticks: u64,
    /// Robot-ticks on which the filter changed the command.
    pub interventions: u64,
    /// Robot-ticks on which it braked.
    pub brakes: u64,
    /// Robot-ticks on which its deadlock rule sidestepped.
    pub sidesteps: u64,
    /// Robot-ticks that started inside a safety distance.
    pub escapes: u64,
}

impl FilterCounts {
    /// Adds another tally to this one.
    pub fn add(&mut self, other: &FilterCounts) {
        self.ticks += other.ticks;
        self.interventions += other.interventions;
        self.brakes += other.brakes;
        self.sidesteps += other.sidesteps;
        self.escapes += other.escapes;
    }
}

/// One safety filter per robot of a team.
pub struct TeamFilter {
    config: SafetyConfig,
    filters: Vec<SafetyFilter>,
    neighbours: Vec<NeighbourState>,
    /// What the filters did since this team filter was made.
    pub counts: FilterCounts,
}

impl TeamFilter {
    pub fn new(config: SafetyConfig) -> Self {
        Self {
            config,
            filters: Vec::new(),
            neighbours: Vec::new(),
            counts: FilterCounts::default(),
        }
    }

    pub fn config(&self) -> &SafetyConfig {
        &self.config
    }

    /// Replaces each robot's action by its filter's safe one. `percepts` are the robots'
    /// own (their poses and the neighbours they sense); obstacles and arena come from `env`.
    pub fn filter(&mut self, env: &Env, percepts: &[Percept], actions: &mut [[f32; 2]]) {
        if self.filters.len() != actions.len() {
            self.filters = (0..actions.len())
                .map(|_| SafetyFilter::new(self.config.clone()))
                .collect();
        }
        let top_speed = env.config().calibration.top_speed();
        let arena = Arena::square(env.config().arena_half_extent_m);
        let obstacles = &env.world().obstacles;
        for ((percept, action), filter) in percepts
            .iter()
            .zip(actions.iter_mut())
            .zip(&mut self.filters)
        {
            let body = Vec2::new(action[0], action[1]) * top_speed;
            self.neighbours.clear();
            self.neighbours.extend(
                percept
                    .neighbours
                    .iter()
                    .map(|n| NeighbourState::cooperative(n.pose)),
            );
            let out = filter.filter(&SafetyInput {
                pose: percept.pose,
                nominal: percept.pose.transform_vector(&body),
                neighbours: &self.neighbours,
                obstacles,
                arena: Some(arena),
                pose_age_margin_m: 0.0,
            });
            self.counts.ticks += 1;
            self.counts.interventions += out.intervened as u64;
            self.counts.brakes += out.is_braking() as u64;
            self.counts.sidesteps += out.sidestep as u64;
            self.counts.escapes += (out.violated > 0) as u64;
            *action = out.action(&percept.pose, top_speed);
        }
    }
}

/// A team policy whose every action passes through each robot's own safety filter.
pub struct SafeTeam<P> {
    inner: P,
    /// The filters and their counts.
    pub filter: TeamFilter,
}

impl<P: TeamPolicy> SafeTeam<P> {
    pub fn new(inner: P, config: SafetyConfig) -> Self {
        Self {
            inner,
            filter: TeamFilter::new(config),
        }
    }
}

impl<P: TeamPolicy> TeamPolicy for SafeTeam<P> {
    fn reset(&mut self, n_agents: usize) {
        self.inner.reset(n_agents);
    }

    fn act(&mut self, input: &PolicyInput<'_>, actions: &mut [[f32; 2]]) {
        self.inner.act(input, actions);
        self.filter.filter(input.env, input.percepts, actions);
    }
}
