//! Predator-Prey's prey: its escape and wander rules and the curriculum's knobs.

use super::*;

impl Env {
    /// Sets the prey's flee speed (fraction of the robots' top speed) from the next control
    /// step on, as a training curriculum does; every other parameter stays fixed for the
    /// life of the environment.
    pub fn set_prey_speed_fraction(&mut self, fraction: f32) -> Result<(), crate::SimError> {
        if !(fraction.is_finite() && fraction > 0.0) {
            return Err(crate::SimError::Config(format!(
                "prey_speed_fraction must be a positive number, got {fraction}"
            )));
        }
        self.config.prey_speed_fraction = fraction;
        Ok(())
    }

    /// Makes this share of the next episodes (0 to 1) start with the prey in sight of a
    /// predator, 0.25 m to 90 % of the sensing radius from the nearest one, as a training
    /// curriculum does; the others start as the task does. At 0 (the default) no draw is
    /// made, so episodes are those of the task bit for bit.
    pub fn set_prey_in_sight_share(&mut self, share: f32) -> Result<(), crate::SimError> {
        if !(0.0..=1.0).contains(&share) {
            return Err(crate::SimError::Config(format!(
                "the share of in-sight prey starts must be in [0, 1], got {share}"
            )));
        }
        self.prey_in_sight_share = share;
        Ok(())
    }

    pub(super) fn step_prey(&mut self, dt: f32) {
        let c = &self.config;
        let a = c.arena_half_extent_m;
        let top = c.calibration.top_speed();
        let flee_r2 = c.prey_flee_radius_m * c.prey_flee_radius_m;
        let body_radius = c.calibration.body_radius_m;
        let wall_reach = c.prey_wall_reach_m;
        let waypoint_half = a - c.start_wall_clearance_m;
        let (flee_speed, wander_speed) =
            (c.prey_speed_fraction * top, c.prey_wander_fraction * top);
        let mut prey = self.prey.expect("called for Predator-Prey");
        let threatened = self.world.robots.iter().any(|r| {
            let d2 = (prey.position - r.position()).norm_squared();
            d2 < flee_r2
        });
        let (dir, speed) = if threatened {
            // Of 16 headings, the one that keeps the nearest predator farthest a second
            // ahead (predators extrapolated at their velocity), away from walls and corners.
            let lookahead = 1.0;
            let limit = a - body_radius;
            let score = |d: Vec2| {
                let q = prey.position + d * (flee_speed * lookahead);
                let q = Point::new(q.x.clamp(-limit, limit), q.y.clamp(-limit, limit));
                let nearest = self
                    .world
                    .robots
                    .iter()
                    .map(|r| (q - (r.position() + r.velocity() * lookahead)).norm())
                    .fold(f32::INFINITY, f32::min);
                let cornered: f32 = [a - q.x, q.x + a, a - q.y, q.y + a]
                    .iter()
                    .map(|gap| (wall_reach - gap).max(0.0))
                    .sum();
                nearest - cornered
            };
            let best = (0..16)
                .map(|k| unit_vector(k as f32 * std::f32::consts::TAU / 16.0))
                .max_by(|x, y| score(*x).total_cmp(&score(*y)))
                .expect("sixteen headings");
            (best, flee_speed)
        } else {
            if (prey.waypoint - prey.position).norm() < 0.05 * a {
                prey.waypoint = self.random_point(waypoint_half);
            }
            let to = prey.waypoint - prey.position;
            (to / to.norm().max(1e-6), wander_speed)
        };
        prey.velocity = dir * speed;
        let limit = a - body_radius;
        let next = prey.position + prey.velocity * dt;
        prey.position = Point::new(next.x.clamp(-limit, limit), next.y.clamp(-limit, limit));
        self.prey = Some(prey);
    }
}
