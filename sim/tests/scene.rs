//! The percept a robot assembles from tracked poses ([`Scene`]) equals the simulator's own.

use hcswarm_core::velocity::{Motion, finite_difference};
use hcswarm_core::{Percept, Pose2, Task};
use hcswarm_sim::{Env, Scene, TaskConfig, Tracked};

#[test]
fn tracked_poses_give_the_simulators_percept() {
    // Track every body of a running episode from its last two poses: the assembled
    // percept is the one the simulator hands its robot.
    for (task, n) in [
        (Task::Navigation, 5),
        (Task::PredatorPrey, 4),
        (Task::Rendezvous, 6),
    ] {
        let config = TaskConfig::new(task, n);
        let mut env = Env::new(config.clone(), 3).unwrap();
        let dt = config.control_period_s;
        let mut before: Vec<Pose2> = env.world().robots.iter().map(|r| r.pose).collect();
        let mut prey_before = env.prey().map(|p| p.position);
        for step in 0..30 {
            let actions: Vec<[f32; 2]> = (0..n)
                .map(|i| [0.6, ((i + step) % 3) as f32 * 0.4 - 0.4])
                .collect();
            env.step(&actions);
            let now: Vec<Pose2> = env.world().robots.iter().map(|r| r.pose).collect();
            let tracked: Vec<Tracked> = now
                .iter()
                .zip(&before)
                .map(|(p, b)| Tracked {
                    pose: *p,
                    motion: finite_difference(b, p, dt),
                })
                .collect();
            let prey = env.prey().map(|p| Tracked {
                pose: hcswarm_core::pose(p.position.x, p.position.y, 0.0),
                motion: Motion {
                    velocity: (p.position - prey_before.unwrap()) / dt,
                    ..Motion::default()
                },
            });
            let scene = Scene::for_task(&config, env.target());
            for i in 0..n {
                let others: Vec<Tracked> = (0..n).filter(|&j| j != i).map(|j| tracked[j]).collect();
                let mut assembled = Percept::default();
                scene.percept_into(&tracked[i], &others, prey.as_ref(), &mut assembled);
                let simulated = env.percept(i);
                assert_eq!(assembled.neighbours.len(), simulated.neighbours.len());
                for (a, s) in assembled.neighbours.iter().zip(&simulated.neighbours) {
                    assert_eq!(a.pose, s.pose);
                    assert!((a.velocity - s.velocity).norm() < 1e-4);
                }
                assert_eq!(assembled.nearest_wall_point, simulated.nearest_wall_point);
                assert_eq!(assembled.obstacles, simulated.obstacles);
                assert_eq!(assembled.target, simulated.target);
                assert_eq!(assembled.prey.is_some(), simulated.prey.is_some());
                assert!((assembled.twist.v - simulated.twist.v).abs() < 1e-4);
                assert!((assembled.twist.w - simulated.twist.w).abs() < 1e-4);
            }
            before = now;
            prey_before = env.prey().map(|p| p.position);
        }
    }
}
