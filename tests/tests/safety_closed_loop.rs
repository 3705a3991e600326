//! The safety filter on every robot of a simulated team with adversarial nominal controls:
//! no collisions with the filter, collisions without it.

use hcswarm_core::{Point, PoseExt, Task};
use hcswarm_safety::{Arena, NeighbourState, SafetyConfig, SafetyFilter, SafetyInput};
use hcswarm_sim::{Env, TaskConfig};

const EPISODES: u64 = 12;
const STEPS: u32 = 300;

#[derive(Clone, Copy)]
enum Adversary {
    /// Everyone drives at full speed for the arena centre.
    Centre,
    /// Everyone drives at full speed for the robot opposite in the team's order.
    Partner,
}

/// Robot-robot contacts summed over the episodes, and braking ticks.
fn run(adversary: Adversary, filtered: bool) -> (u32, u32) {
    let n = 10;
    let mut contacts = 0;
    let mut brakes = 0;
    let safety = SafetyConfig::default();
    for seed in 0..EPISODES {
        let config = TaskConfig::new(Task::Rendezvous, n);
        assert_eq!(config.projection_distance_m, safety.projection_distance_m);
        let top_speed = config.calibration.top_speed();
        let half = config.arena_half_extent_m;
        let sensing = config.sensing_radius_m;
        let mut env = Env::new(config, 100 + seed).unwrap();
        let mut filters: Vec<SafetyFilter> =
            (0..n).map(|_| SafetyFilter::new(safety.clone())).collect();
        let mut actions = vec![[0.0f32; 2]; n];
        let mut neighbours = Vec::with_capacity(n);
        for _ in 0..STEPS {
            let robots = env.world().robots.clone();
            for (i, me) in robots.iter().enumerate() {
                let goal = match adversary {
                    Adversary::Centre => Point::origin(),
                    Adversary::Partner => robots[(i + n / 2) % n].pose.position(),
                };
                let to_goal = goal - me.pose.position();
                let nominal = to_goal * (top_speed / to_goal.norm().max(1e-6));
                if !filtered {
                    let body = me.pose.inverse_transform_vector(&nominal) * (1.0 / top_speed);
                    actions[i] = [body.x, body.y];
                    continue;
                }
                neighbours.clear();
                neighbours.extend(robots.iter().enumerate().filter_map(|(j, other)| {
                    let near = (other.pose.position() - me.pose.position()).norm() <= sensing;
                    (j != i && near).then(|| NeighbourState::cooperative(other.pose))
                }));
                let out = filters[i].filter(&SafetyInput {
                    pose: me.pose,
                    nominal,
                    neighbours: &neighbours,
                    obstacles: &[],
                    arena: Some(Arena::square(half)),
                });
                brakes += out.is_braking() as u32;
                actions[i] = out.action(&me.pose, top_speed);
            }
            contacts += env.step(&actions).contacts.robot_robot;
        }
    }
    (contacts, brakes)
}

#[test]
fn filter_prevents_every_collision_under_adversarial_commands() {
    for adversary in [Adversary::Centre, Adversary::Partner] {
        let (with_filter, brakes) = run(adversary, true);
        let (without, _) = run(adversary, false);
        println!(
            "{} episodes x {STEPS} steps, 10 robots: {with_filter} contacts with the filter ({brakes} braking ticks), {without} without",
            EPISODES
        );
        assert_eq!(with_filter, 0, "collisions despite the filter");
        assert!(
            without > 0,
            "the scene must be dangerous without the filter"
        );
    }
}
