//! A uniform grid of points for neighbour queries in large teams: built in O(N) per query
//! pass, so sensing and contacts cost O(N * neighbours) instead of O(N^2).
//!
//! Teams of at most [`GRID_MIN_ROBOTS`] robots keep the all-pairs passes: at that size
//! they are faster, and the bundled models' tasks step exactly as they were trained.

use hcswarm_core::Point;

/// Teams larger than this use the grid for sensing and contacts.
pub const GRID_MIN_ROBOTS: usize = 32;

/// Point indices bucketed by square cells of side `cell` over the square `[-h, h]^2`
/// (points outside are clamped into the border cells).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Grid {
    cell: f32,
    half_extent: f32,
    side: usize,
    /// `starts[c]..starts[c + 1]` are the cell `c`'s entries in `items`.
    starts: Vec<u32>,
    items: Vec<u32>,
    /// Cell of each point, reused between builds.
    cells: Vec<u32>,
}

impl Grid {
    /// Buckets `points`; a query of radius at most `cell` finds every point within it.
    pub fn build(
        &mut self,
        points: impl ExactSizeIterator<Item = Point>,
        half_extent: f32,
        cell: f32,
    ) {
        assert!(
            cell > 0.0 && half_extent > 0.0,
            "a grid needs positive sizes"
        );
        self.cell = cell;
        self.half_extent = half_extent;
        self.side = ((2.0 * half_extent / cell).ceil() as usize).clamp(1, 4096);
        let n_cells = self.side * self.side;
        self.cells.clear();
        self.starts.clear();
        self.starts.resize(n_cells + 1, 0);
        for p in points {
            let c = self.cell_of(p);
            self.cells.push(c as u32);
            self.starts[c + 1] += 1;
        }
        for c in 0..n_cells {
            self.starts[c + 1] += self.starts[c];
        }
        self.items.clear();
        self.items.resize(self.cells.len(), 0);
        let mut next = self.starts.clone();
        for (i, &c) in self.cells.iter().enumerate() {
            let slot = &mut next[c as usize];
            self.items[*slot as usize] = i as u32;
            *slot += 1;
        }
    }

    fn axis(&self, v: f32) -> usize {
        let k = ((v + self.half_extent) / self.cell).floor();
        (k.max(0.0) as usize).min(self.side - 1)
    }

    fn cell_of(&self, p: Point) -> usize {
        self.axis(p.y) * self.side + self.axis(p.x)
    }

    /// Appends to `out` the indices of the points in the 3 x 3 cells around `p`: a superset
    /// of those within `cell` of it, in no particular order.
    pub fn candidates(&self, p: Point, out: &mut Vec<usize>) {
        let (cx, cy) = (self.axis(p.x), self.axis(p.y));
        for y in cy.saturating_sub(1)..=(cy + 1).min(self.side - 1) {
            let row = y * self.side;
            let lo = self.starts[row + cx.saturating_sub(1)] as usize;
            let hi = self.starts[row + (cx + 1).min(self.side - 1) + 1] as usize;
            out.extend(self.items[lo..hi].iter().map(|&i| i as usize));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn candidates_hold_every_point_within_a_cell(
            points in proptest::collection::vec((-2.0f32..2.0, -2.0f32..2.0), 1..200),
            cell in 0.05f32..1.5,
        ) {
            let points: Vec<Point> = points.into_iter().map(|(x, y)| Point::new(x, y)).collect();
            let mut grid = Grid::default();
            grid.build(points.iter().copied(), 1.8, cell);
            let mut found = Vec::new();
            for p in &points {
                found.clear();
                grid.candidates(*p, &mut found);
                let mut seen = found.clone();
                seen.sort_unstable();
                seen.dedup();
                prop_assert_eq!(seen.len(), found.len(), "no index twice");
                for (j, q) in points.iter().enumerate() {
                    if (q - p).norm() <= cell {
                        prop_assert!(found.contains(&j), "{} within {} of {} missed", q, cell, p);
                    }
                }
            }
        }
    }
}
