//! A team policy whose every action passes through each robot's own safety filter, as the
//! robot runtime does: policy, then filter, then wheels.

use hcswarm_core::Obstacle;
use hcswarm_safety::{Arena, NeighbourState, SafetyConfig, SafetyFilter, SafetyInput};
use hcswarm_sim::{PolicyInput, TeamPolicy};

pub struct SafeTeam {
    inner: Box<dyn TeamPolicy>,
    config: SafetyConfig,
    filters: Vec<SafetyFilter>,
    obstacles: Vec<Obstacle>,
    arena: Arena,
    neighbours: Vec<NeighbourState>,
    /// Ticks on which a filter changed its robot's command.
    pub interventions: u64,
    /// Ticks on which a filter braked.
    pub brakes: u64,
}

impl SafeTeam {
    pub fn new(
        inner: Box<dyn TeamPolicy>,
        config: SafetyConfig,
        obstacles: Vec<Obstacle>,
        arena: Arena,
    ) -> Self {
        Self {
            inner,
            config,
            filters: Vec::new(),
            obstacles,
            arena,
            neighbours: Vec::new(),
            interventions: 0,
            brakes: 0,
        }
    }
}

impl TeamPolicy for SafeTeam {
    fn reset(&mut self, n_agents: usize) {
        self.inner.reset(n_agents);
        self.filters = (0..n_agents)
            .map(|_| SafetyFilter::new(self.config.clone()))
            .collect();
    }

    fn act(&mut self, input: &PolicyInput<'_>, actions: &mut [[f32; 2]]) {
        self.inner.act(input, actions);
        if self.filters.len() != actions.len() {
            self.reset(actions.len());
        }
        for ((percept, action), filter) in input
            .percepts
            .iter()
            .zip(actions.iter_mut())
            .zip(&mut self.filters)
        {
            let body = hcswarm_core::Vec2::new(action[0], action[1]) * input.top_speed;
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
                obstacles: &self.obstacles,
                arena: Some(self.arena),
            });
            self.interventions += out.intervened as u64;
            self.brakes += out.is_braking() as u64;
            *action = out.action(&percept.pose, input.top_speed);
        }
    }
}
