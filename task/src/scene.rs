//! What a robot knows of its arena without sensing it, and the percept it assembles from
//! tracked poses: the path real robots take, where motion capture measures every body and
//! the walls, obstacles and target come from the task's configuration.
//!
//! The rules are the simulator's own (`hcswarm_sim::Env::percept_into`; `sim/tests/scene.rs` checks them rule for rule): neighbours and the prey
//! count within the sensing radius, the wall point is the nearest boundary point, every
//! obstacle gives its nearest surface point.

use crate::TaskConfig;
use crate::layout::{navigation_obstacles, nearest_wall_point};
use hcswarm_core::{
    NeighbourPercept, Obstacle, ObstaclePercept, Percept, Pose2, PoseExt, SceneMsg, TargetPercept,
    Task, TrackPercept, WIRE_VERSION, velocity::Motion,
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

    /// The scene message ([`SceneMsg`], `hcswarm/<swarm>/sim/scene`) of this scene for
    /// `config`'s team `robots`: episode 0, seed 0 and no stamp, which the simulator node
    /// fills in for each episode; the view draws the arena from it.
    pub fn message(&self, config: &TaskConfig, robots: Vec<String>) -> SceneMsg {
        SceneMsg {
            wire: WIRE_VERSION,
            episode: 0,
            stamp_ns: 0,
            task: config.task,
            half_extent: self.half_extent,
            obstacles: self.obstacles.clone(),
            target: self.target,
            sensing_radius: self.sensing_radius,
            robot_radius: config.calibration.body_radius_m,
            robots,
            seed: 0,
            // A derived serialisation of plain numbers and enums: it cannot fail.
            config_json: serde_json::to_string(config).unwrap_or_default(),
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
