//! Each task's completion rule and the progress potential its reward is shaped by.

use super::*;

impl Env {
    pub(super) fn compute_potential(&self) -> f32 {
        let robots = &self.world.robots;
        let mean =
            |f: &dyn Fn(&RobotBody) -> f32| robots.iter().map(f).sum::<f32>() / robots.len() as f32;
        match self.config.task {
            Task::Rendezvous => {
                let c = self.centroid();
                mean(&|r| (r.position() - c).norm())
            }
            Task::Navigation => {
                let t = self.target.expect("navigation has a target");
                mean(&|r| (path_length(r.position(), t.centre, &self.gaps) - t.radius).max(0.0))
            }
            Task::PredatorPrey => {
                let prey = self.prey.expect("predator-prey has a prey").position;
                mean(&|r| (r.position() - prey).norm())
            }
        }
    }

    /// The team's centroid.
    pub fn centroid(&self) -> Point {
        let sum: Vec2 = self
            .world
            .robots
            .iter()
            .map(|r| r.pose.translation.vector)
            .sum();
        Point::from(sum / self.world.robots.len() as f32)
    }

    pub(super) fn prey_distance(&self) -> f32 {
        let prey = self.prey.expect("predator-prey has a prey");
        self.world
            .robots
            .iter()
            .map(|r| (r.position() - prey.position).norm())
            .fold(f32::INFINITY, f32::min)
    }

    /// Whether the task's completion condition holds now.
    pub fn completed(&self) -> bool {
        match self.config.task {
            Task::Rendezvous => {
                let c = self.centroid();
                let r = self.config.gather_radius_m();
                self.world
                    .robots
                    .iter()
                    .all(|b| (b.position() - c).norm() <= r)
            }
            Task::Navigation => {
                let t = self.target.expect("navigation has a target");
                self.world
                    .robots
                    .iter()
                    .all(|b| (b.position() - t.centre).norm() <= t.radius)
            }
            Task::PredatorPrey => self.prey_distance() <= self.config.capture_distance_m(),
        }
    }
}

/// Length of the way from `p` to `target` in the Navigation layout: straight from above
/// the obstacles' line, through the best gap from below it. The progress potential uses it,
/// so moving round an obstacle towards a gap is progress.
fn path_length(p: Point, target: Point, gaps: &[Gap]) -> f32 {
    if p.y >= 0.0 {
        return (target - p).norm();
    }
    gaps.iter()
        .map(|g| (g.centre - p).norm() + (target - g.centre).norm())
        .fold(f32::INFINITY, f32::min)
}
