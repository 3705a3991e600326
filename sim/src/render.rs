//! Pictures of an episode: SVG frames, a trajectory plot, PNG frames and an animated GIF.
//!
//! Everything returns bytes or strings; writing files is the caller's business.

use crate::env::Env;
use hcswarm_core::{Obstacle, Point, Pose2, PoseExt, TargetPercept, Task};
use std::fmt::Write;
use tiny_skia::{FillRule, Paint, PathBuilder, Pixmap, Stroke, Transform};

/// The scene at one control step.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub step: u32,
    pub robots: Vec<Pose2>,
    pub prey: Option<Point>,
    /// Collisions so far in the episode.
    pub collisions: u32,
}

/// A recorded episode: the static scene once, then one [`Frame`] per step.
#[derive(Clone, Debug, PartialEq)]
pub struct Recording {
    pub task: Task,
    pub half_extent: f32,
    pub body_radius: f32,
    pub sensing_radius: f32,
    pub obstacles: Vec<Obstacle>,
    pub target: Option<TargetPercept>,
    pub frames: Vec<Frame>,
}

/// Robot colours, cycled.
const PALETTE: [(u8, u8, u8); 10] = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
];

fn colour(i: usize) -> (u8, u8, u8) {
    PALETTE[i % PALETTE.len()]
}

impl Recording {
    /// An empty recording of `env`'s static scene.
    pub fn new(env: &Env) -> Self {
        let c = env.config();
        Self {
            task: c.task,
            half_extent: c.arena_half_extent_m,
            body_radius: c.calibration.body_radius_m,
            sensing_radius: c.sensing_radius_m,
            obstacles: env.world().obstacles.clone(),
            target: env.target(),
            frames: Vec::new(),
        }
    }

    /// Appends `env`'s current scene.
    pub fn push(&mut self, env: &Env) {
        self.frames.push(Frame {
            step: env.episode_step(),
            robots: env.world().robots.iter().map(|r| r.pose).collect(),
            prey: env.prey().map(|p| p.position),
            collisions: env.episode_collisions(),
        });
    }

    fn svg_header(&self, out: &mut String) {
        let h = self.half_extent;
        let _ = write!(
            out,
            r##"<svg xmlns="http://www.w3.org/2000/svg" viewBox="{} {} {} {}" width="600" height="600">"##,
            -h,
            -h,
            2.0 * h,
            2.0 * h
        );
        // World y points up; SVG y points down.
        let _ = write!(
            out,
            r##"<g transform="scale(1,-1)" stroke-width="{}">"##,
            0.004 * h
        );
        let _ = write!(
            out,
            r##"<rect x="{}" y="{}" width="{}" height="{}" fill="#f7f7f2" stroke="#333"/>"##,
            -h,
            -h,
            2.0 * h,
            2.0 * h
        );
        if let Some(t) = self.target {
            let _ = write!(
                out,
                r##"<circle cx="{}" cy="{}" r="{}" fill="#c8e6c9" stroke="#2e7d32"/>"##,
                t.centre.x, t.centre.y, t.radius
            );
        }
        for o in &self.obstacles {
            match *o {
                Obstacle::Circle { centre, radius } => {
                    let _ = write!(
                        out,
                        r##"<circle cx="{}" cy="{}" r="{}" fill="#555"/>"##,
                        centre.x, centre.y, radius
                    );
                }
                Obstacle::Box {
                    centre,
                    half_extents,
                } => {
                    let _ = write!(
                        out,
                        r##"<rect x="{}" y="{}" width="{}" height="{}" fill="#555"/>"##,
                        centre.x - half_extents.x,
                        centre.y - half_extents.y,
                        2.0 * half_extents.x,
                        2.0 * half_extents.y
                    );
                }
            }
        }
    }

    fn svg_robots(&self, frame: &Frame, out: &mut String) {
        let r = self.body_radius;
        for (i, pose) in frame.robots.iter().enumerate() {
            let (cr, cg, cb) = colour(i);
            let tip = pose.position() + pose.forward() * r;
            let _ = write!(
                out,
                r##"<circle cx="{}" cy="{}" r="{}" fill="rgb({cr},{cg},{cb})" stroke="#222"/><line x1="{}" y1="{}" x2="{}" y2="{}" stroke="#fff"/>"##,
                pose.position().x,
                pose.position().y,
                r,
                pose.position().x,
                pose.position().y,
                tip.x,
                tip.y
            );
        }
        if let Some(p) = frame.prey {
            let _ = write!(
                out,
                r##"<circle cx="{}" cy="{}" r="{}" fill="#e53935" stroke="#000"/>"##,
                p.x, p.y, r
            );
        }
    }

    fn svg_footer(&self, frame: &Frame, out: &mut String) {
        let h = self.half_extent;
        let _ = write!(
            out,
            r##"</g><text x="{}" y="{}" font-size="{}" font-family="sans-serif">{} step {} collisions {}</text></svg>"##,
            -h + 0.03 * h,
            -h + 0.08 * h,
            0.06 * h,
            self.task,
            frame.step,
            frame.collisions
        );
    }

    /// Frame `index` as a standalone SVG document.
    pub fn frame_svg(&self, index: usize) -> Option<String> {
        let frame = self.frames.get(index)?;
        let mut out = String::new();
        self.svg_header(&mut out);
        self.svg_robots(frame, &mut out);
        self.svg_footer(frame, &mut out);
        Some(out)
    }

    /// The whole episode in one SVG: every robot's path, and the final scene on top.
    pub fn trajectory_svg(&self) -> Option<String> {
        let last = self.frames.last()?;
        let mut out = String::new();
        self.svg_header(&mut out);
        let n = last.robots.len();
        for i in 0..n {
            let (cr, cg, cb) = colour(i);
            let _ = write!(
                out,
                r##"<polyline fill="none" stroke="rgb({cr},{cg},{cb})" points=""##
            );
            for f in &self.frames {
                let p = f.robots[i].position();
                let _ = write!(out, "{},{} ", p.x, p.y);
            }
            out.push_str(r##""/>"##);
        }
        if last.prey.is_some() {
            out.push_str(
                r##"<polyline fill="none" stroke="#e53935" stroke-dasharray="0.02" points=""##,
            );
            for p in self.frames.iter().filter_map(|f| f.prey) {
                let _ = write!(out, "{},{} ", p.x, p.y);
            }
            out.push_str(r##""/>"##);
        }
        self.svg_robots(last, &mut out);
        self.svg_footer(last, &mut out);
        Some(out)
    }

    /// Frame `index` as `size` x `size` RGB pixels, row-major (the Python package's
    /// `render`).
    pub fn frame_rgb(&self, index: usize, size: u32) -> Option<Vec<u8>> {
        let pixmap = self.frame_pixmap(index, size)?;
        // The background is opaque and every shape is drawn over it: alpha is 255.
        Some(
            pixmap
                .data()
                .chunks_exact(4)
                .flat_map(|p| [p[0], p[1], p[2]])
                .collect(),
        )
    }

    /// Frame `index` rasterised to a square pixmap `size` pixels wide.
    pub fn frame_pixmap(&self, index: usize, size: u32) -> Option<Pixmap> {
        let frame = self.frames.get(index)?;
        let mut pixmap = Pixmap::new(size, size)?;
        pixmap.fill(tiny_skia::Color::from_rgba8(247, 247, 242, 255));
        let h = self.half_extent;
        let k = size as f32 / (2.0 * h);
        // World (x, y) -> pixel (k (x + h), k (h - y)).
        let to_px = Transform::from_row(k, 0.0, 0.0, -k, k * h, k * h);
        let mut paint = Paint {
            anti_alias: true,
            ..Paint::default()
        };
        let fill_circle = |pixmap: &mut Pixmap, paint: &Paint, c: Point, r: f32| {
            if let Some(path) = PathBuilder::from_circle(c.x, c.y, r) {
                pixmap.fill_path(&path, paint, FillRule::Winding, to_px, None);
            }
        };
        if let Some(t) = self.target {
            paint.set_color_rgba8(200, 230, 201, 255);
            fill_circle(&mut pixmap, &paint, t.centre, t.radius);
        }
        paint.set_color_rgba8(85, 85, 85, 255);
        for o in &self.obstacles {
            match *o {
                Obstacle::Circle { centre, radius } => {
                    fill_circle(&mut pixmap, &paint, centre, radius)
                }
                Obstacle::Box {
                    centre,
                    half_extents,
                } => {
                    if let Some(rect) = tiny_skia::Rect::from_xywh(
                        centre.x - half_extents.x,
                        centre.y - half_extents.y,
                        2.0 * half_extents.x,
                        2.0 * half_extents.y,
                    ) {
                        pixmap.fill_rect(rect, &paint, to_px, None);
                    }
                }
            }
        }
        let stroke = Stroke {
            width: 0.006 * h,
            ..Stroke::default()
        };
        for (i, pose) in frame.robots.iter().enumerate() {
            let (r, g, b) = colour(i);
            paint.set_color_rgba8(r, g, b, 255);
            fill_circle(&mut pixmap, &paint, pose.position(), self.body_radius);
            let tip = pose.position() + pose.forward() * self.body_radius;
            let mut pb = PathBuilder::new();
            pb.move_to(pose.position().x, pose.position().y);
            pb.line_to(tip.x, tip.y);
            if let Some(path) = pb.finish() {
                paint.set_color_rgba8(255, 255, 255, 255);
                pixmap.stroke_path(&path, &paint, &stroke, to_px, None);
            }
        }
        if let Some(p) = frame.prey {
            paint.set_color_rgba8(229, 57, 53, 255);
            fill_circle(&mut pixmap, &paint, p, self.body_radius);
        }
        Some(pixmap)
    }

    /// Frame `index` as PNG bytes.
    pub fn frame_png(&self, index: usize, size: u32) -> Option<Vec<u8>> {
        self.frame_pixmap(index, size)?.encode_png().ok()
    }

    /// Every `every`-th frame (and the last) as an animated GIF, looping, played at `fps`.
    pub fn gif(&self, size: u32, every: usize, fps: u16) -> Result<Vec<u8>, gif::EncodingError> {
        let mut bytes = Vec::new();
        {
            let side = size.min(u16::MAX as u32) as u16;
            let mut encoder = gif::Encoder::new(&mut bytes, side, side, &[])?;
            encoder.set_repeat(gif::Repeat::Infinite)?;
            let every = every.max(1);
            let last = self.frames.len().saturating_sub(1);
            let delay = (100 / fps.max(1)).max(2);
            for index in (0..self.frames.len()).filter(|i| i % every == 0 || *i == last) {
                let Some(pixmap) = self.frame_pixmap(index, side as u32) else {
                    continue;
                };
                let mut rgba = pixmap.take();
                let mut frame = gif::Frame::from_rgba_speed(side, side, &mut rgba, 10);
                frame.delay = delay;
                encoder.write_frame(&frame)?;
            }
        }
        Ok(bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{LocalPolicy, TaskConfig, run_episode};

    fn recorded(task: Task) -> Recording {
        let mut env = Env::new(TaskConfig::new(task, 3), 5).unwrap();
        let mut rec = Recording::new(&env);
        run_episode(&mut env, &mut LocalPolicy::new(), Some(&mut rec));
        rec
    }

    #[test]
    fn pictures_are_well_formed_and_show_the_scene() {
        let rec = recorded(Task::Navigation);
        assert!(rec.frames.len() > 2);
        let svg = rec.frame_svg(0).unwrap();
        assert!(svg.starts_with("<svg") && svg.ends_with("</svg>"));
        // Three robots, the target region and the circular obstacle.
        assert_eq!(svg.matches("<circle").count(), 3 + 1 + 1);
        assert!(svg.contains("navigation step 0"));
        let trajectory = rec.trajectory_svg().unwrap();
        assert_eq!(trajectory.matches("<polyline").count(), 3);
        let png = rec.frame_png(rec.frames.len() - 1, 64).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        let gif = rec.gif(64, 10, 20).unwrap();
        assert_eq!(&gif[..6], b"GIF89a");
        // Pixels differ between the first and the last frame: the robots moved.
        let first = rec.frame_pixmap(0, 64).unwrap();
        let last = rec.frame_pixmap(rec.frames.len() - 1, 64).unwrap();
        assert_ne!(first.data(), last.data());
    }

    #[test]
    fn predator_prey_draws_the_prey() {
        let rec = recorded(Task::PredatorPrey);
        assert!(rec.frames.iter().all(|f| f.prey.is_some()));
        let svg = rec.frame_svg(0).unwrap();
        assert_eq!(svg.matches("<circle").count(), 3 + 1);
        assert!(rec.frame_svg(rec.frames.len()).is_none());
    }
}
