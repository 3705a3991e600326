//! What a robot knows of its arena without sensing it, and the percept it assembles from
//! tracked poses: the path real robots take, where motion capture measures every body and
//! the walls, obstacles and target come from the task's configuration.
//!
//! The rules are the simulator's own ([`crate::Env::percept_into`]): neighbours and the prey
//! count within the sensing radius, the wall point is the nearest boundary point, every
//! obstacle gives its nearest surface point.

use crate::TaskConfig;
use crate::env::navigation_obstacles;
use crate::world::nearest_wall_point;
use hcswarm_core::{
    NeighbourPercept, Obstacle, ObstaclePercept, Percept, Pose2, PoseExt, TargetPercept, Task,
    TrackPercept, velocity::Motion,
};

/// A body as motion capture tracks it: the latest pose and the motion estimated from the
/// poses before it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Tracked {
    pub pose: Pose2,
    pub motion: Motion,
}

/// The static part of a task's world.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// Half the side of the square arena centred on the origin.
    pub half_extent: f32,
    pub obstacles: Vec<Obstacle>,
    /// Navigation's target region.
    pub target: Option<TargetPercept>,
    pub sensing_radius: f32,
}

impl Scene {
    /// The arena and obstacles of `config`'s task; `target` is Navigation's target region
    /// (the simulator draws one per episode; on the floor it is where the goal was marked).
    pub fn for_task(config: &TaskConfig, target: Option<TargetPercept>) -> Self {
        let obstacles = match config.task {
            Task::Navigation => navigation_obstacles(config.arena_half_extent_m),
            _ => Vec::new(),
        };
        Self {
            half_extent: config.arena_half_extent_m,
            obstacles,
            target,
            sensing_radius: config.sensing_radius_m,
        }
    }

    /// Fills `out` with the percept of the robot tracked as `me`, among the other tracked
    /// robots of the team and the prey, reusing `out`'s allocations.
    pub fn percept_into(
        &self,
        me: &Tracked,
        others: &[Tracked],
        prey: Option<&Tracked>,
        out: &mut Percept,
    ) {
        out.clear();
        let here = me.pose.position();
        out.pose = me.pose;
        out.twist = me.motion.twist;
        out.velocity = me.motion.velocity;
        let r2 = self.sensing_radius * self.sensing_radius;
        out.neighbours.extend(
            others
                .iter()
                .filter(|o| (o.pose.position() - here).norm_squared() <= r2)
                .map(|o| NeighbourPercept {
                    pose: o.pose,
                    velocity: o.motion.velocity,
                }),
        );
        out.nearest_wall_point = nearest_wall_point(self.half_extent, here);
        out.prey = prey
            .filter(|p| (p.pose.position() - here).norm_squared() <= r2)
            .map(|p| TrackPercept {
                position: p.pose.position(),
                velocity: p.motion.velocity,
            });
        out.target = self.target;
        out.obstacles
            .extend(self.obstacles.iter().map(|o| ObstaclePercept {
                nearest_point: o.nearest_point(here),
            }));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Env;
    use hcswarm_core::velocity::finite_difference;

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
                    let others: Vec<Tracked> =
                        (0..n).filter(|&j| j != i).map(|j| tracked[j]).collect();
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
}
