//! The arena and Navigation's obstacle layout, drawn for any arena size: what the simulator
//! builds its world from and what a robot on the floor knows without sensing it.

use hcswarm_core::{Obstacle, Point, Vec2};
use serde::{Deserialize, Serialize};

/// One gap of the Navigation layout: where a robot passes between two of the walls and
/// obstacles.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Gap {
    /// Midpoint of the gap's narrowest section.
    pub centre: Point,
    /// Width of the narrowest section.
    pub width: f32,
}

/// Half-extent of the default arena, the one Navigation's layout is drawn for.
const NAVIGATION_TILE_HALF_EXTENT: f32 = 1.5;

/// Width of each Navigation gap, as a fraction of a layout tile's half-width.
const NAVIGATION_GAP: f32 = 0.24;

/// How many copies of Navigation's layout lie side by side in an arena of half-extent `a`:
/// `round(a / 1.5 m)`, at least one. The default arena and every arena up to 2.25 m (teams up
/// to 22 robots) hold one; 100 robots' 4.74 m hold three, 1000 robots' 15 m ten.
pub fn navigation_tiles(a: f32) -> usize {
    ((a / NAVIGATION_TILE_HALF_EXTENT).round() as usize).max(1)
}

/// Half-width of one Navigation layout tile in an arena of half-extent `a`: `a / tiles`,
/// between 0.75 and 1.5 times the default arena's (1.58 m for 100 robots, 1.5 m for 1000), so
/// the obstacles a robot of a large team meets are about the size of those it trained among.
pub fn navigation_tile_half_width(a: f32) -> f32 {
    a / navigation_tiles(a) as f32
}

/// The measures of Navigation's layout tiles in an arena of half-extent `a`.
struct Tiles {
    a: f32,
    count: usize,
    /// Half-width of a tile, `s`.
    half_width: f32,
    /// Width of a single gap, `0.24 s`.
    gap: f32,
    /// The circle's radius, `0.3 s`.
    radius: f32,
}

impl Tiles {
    fn new(a: f32) -> Self {
        let s = navigation_tile_half_width(a);
        Self {
            a,
            count: navigation_tiles(a),
            half_width: s,
            gap: NAVIGATION_GAP * s,
            radius: 0.3 * s,
        }
    }

    /// The x of tile `i`'s centre and of its circle's centre.
    fn centres(&self, i: usize) -> (f32, f32) {
        let s = self.half_width;
        let centre = -self.a + (2 * i + 1) as f32 * s;
        (centre, centre - s + self.gap + self.radius)
    }
}

/// Navigation's obstacles for an arena of half-extent `a`, west to east: per layout tile
/// ([`navigation_tiles`], half-width `s`) a circle of radius `0.3 s` and a box `0.3 s` high,
/// leaving gaps of `0.24 s` (0.36 m in the default 3 m arena, which holds one tile) at the
/// tile's edges and between the two.
pub fn navigation_obstacles(a: f32) -> Vec<Obstacle> {
    let t = Tiles::new(a);
    let mut obstacles = Vec::with_capacity(2 * t.count);
    for i in 0..t.count {
        let (centre, circle_x) = t.centres(i);
        let box_left = circle_x + t.radius + t.gap;
        let box_right = centre + t.half_width - t.gap;
        obstacles.push(Obstacle::Circle {
            centre: Point::new(circle_x, 0.0),
            radius: t.radius,
        });
        obstacles.push(Obstacle::Box {
            centre: Point::new(0.5 * (box_left + box_right), 0.0),
            half_extents: Vec2::new(0.5 * (box_right - box_left), 0.15 * t.half_width),
        });
    }
    obstacles
}

/// Navigation's gaps for an arena of half-extent `a`, west to east: at the west wall, between
/// each tile's circle and box, between two tiles (the two tiles' edge gaps side by side, one
/// gap twice as wide) and at the east wall; three in an arena of one tile.
pub fn navigation_gaps(a: f32) -> Vec<Gap> {
    let t = Tiles::new(a);
    let gap_at = |x: f32, width: f32| Gap {
        centre: Point::new(x, 0.0),
        width,
    };
    let mut gaps = Vec::with_capacity(2 * t.count + 1);
    gaps.push(gap_at(-a + 0.5 * t.gap, t.gap));
    for i in 0..t.count {
        let (centre, circle_x) = t.centres(i);
        gaps.push(gap_at(circle_x + t.radius + 0.5 * t.gap, t.gap));
        if i + 1 < t.count {
            gaps.push(gap_at(centre + t.half_width, 2.0 * t.gap));
        }
    }
    gaps.push(gap_at(a - 0.5 * t.gap, t.gap));
    gaps
}

/// The boundary point closest to `p` of the square arena of half-extent `h` centred on the
/// origin.
pub fn nearest_wall_point(h: f32, p: Point) -> Point {
    let gaps = [h - p.x, p.x + h, h - p.y, p.y + h];
    let (side, _) =
        gaps.iter().enumerate().fold(
            (0, f32::INFINITY),
            |best, (i, &g)| if g < best.1 { (i, g) } else { best },
        );
    match side {
        0 => Point::new(h, p.y),
        1 => Point::new(-h, p.y),
        2 => Point::new(p.x, h),
        _ => Point::new(p.x, -h),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn navigation_gaps_lie_between_the_obstacles() {
        for (a, tiles) in [(1.5, 1), (2.2, 1), (2.4, 2), (4.74, 3), (15.0, 10)] {
            assert_eq!(navigation_tiles(a), tiles, "{a}");
            let obstacles = navigation_obstacles(a);
            let gaps = navigation_gaps(a);
            assert_eq!(obstacles.len(), 2 * tiles);
            assert_eq!(gaps.len(), 2 * tiles + 1);
            let s = navigation_tile_half_width(a);
            assert!((0.75 * 1.5..=1.5 * 1.5).contains(&s), "{a}: {s}");
            for g in &gaps {
                for o in &obstacles {
                    let clearance = o.signed_distance(g.centre);
                    assert!(clearance >= 0.5 * g.width - 1e-4, "{a}: {g:?} {clearance}");
                }
                assert!(g.centre.x.abs() + 0.5 * g.width <= a + 1e-4, "{a}: {g:?}");
            }
            // West to east, every obstacle between two gaps: a robot crossing the obstacles'
            // line at y = 0 is in a gap or touches an obstacle.
            for pair in gaps.windows(2) {
                assert!(pair[0].centre.x < pair[1].centre.x);
                let between = Point::new(0.5 * (pair[0].centre.x + pair[1].centre.x), 0.0);
                assert!(
                    obstacles.iter().any(|o| o.signed_distance(between) < 0.0),
                    "{a}: nothing between {pair:?}"
                );
            }
        }
    }

    #[test]
    fn one_tile_keeps_the_default_layout() {
        let a: f32 = 1.5;
        let [circle, bx] = navigation_obstacles(a)[..] else {
            panic!("one tile holds two obstacles");
        };
        assert_eq!(
            circle,
            Obstacle::Circle {
                centre: Point::new(-a + 0.24 * a + 0.3 * a, 0.0),
                radius: 0.3 * a,
            }
        );
        let box_left = -a + 0.24 * a + 0.3 * a + 0.3 * a + 0.24 * a;
        let box_right = a - 0.24 * a;
        assert_eq!(
            bx,
            Obstacle::Box {
                centre: Point::new(0.5 * (box_left + box_right), 0.0),
                half_extents: Vec2::new(0.5 * (box_right - box_left), 0.15 * a),
            }
        );
    }
}
