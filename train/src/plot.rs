//! Learning curves as SVG: one line per group (the mean over its seeds) with a band of one
//! standard deviation. The SVG is written directly, text included, so no font library is
//! needed to draw labels (the viewer renders them).

use crate::TrainError;
use crate::checkpoint::io_error;
use crate::run::METRICS_COLUMNS;
use std::fmt::Write;
use std::path::Path;

/// One run's metric against environment steps.
#[derive(Clone, Debug, PartialEq)]
pub struct Curve {
    pub points: Vec<(f64, f64)>,
}

impl Curve {
    /// Reads `column` of a run's `metrics.csv` against `env_steps`, skipping updates where it
    /// is NaN (no episode ended).
    pub fn from_metrics_csv(path: &Path, column: &str) -> Result<Self, TrainError> {
        let text = std::fs::read_to_string(path).map_err(|e| io_error(path, e))?;
        let bad = |message: String| TrainError::Checkpoint {
            path: path.display().to_string(),
            message,
        };
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
        let find = |name: &str| {
            header.iter().position(|h| *h == name).ok_or_else(|| {
                bad(format!(
                    "no column {name:?} (columns: {})",
                    METRICS_COLUMNS.join(", ")
                ))
            })
        };
        let (xi, yi) = (find("env_steps")?, find(column)?);
        let mut points = Vec::new();
        for (n, line) in lines.enumerate() {
            let cells: Vec<&str> = line.split(',').collect();
            let parse = |i: usize| {
                cells
                    .get(i)
                    .and_then(|c| c.parse::<f64>().ok())
                    .ok_or_else(|| bad(format!("row {} is malformed", n + 2)))
            };
            let (x, y) = (parse(xi)?, parse(yi)?);
            if y.is_finite() {
                points.push((x, y));
            }
        }
        Ok(Self { points })
    }

    /// Linear interpolation at `x` (clamped to the ends); `None` when empty or `x` is past
    /// the last point.
    fn at(&self, x: f64) -> Option<f64> {
        let p = &self.points;
        let last = p.last()?;
        if x > last.0 {
            return None;
        }
        let i = p.partition_point(|q| q.0 < x);
        if i == 0 {
            return Some(p[0].1);
        }
        let (a, b) = (p[i - 1], p[i]);
        let t = if b.0 > a.0 {
            (x - a.0) / (b.0 - a.0)
        } else {
            1.0
        };
        Some(a.1 + t * (b.1 - a.1))
    }
}

/// A sample of a group's curve: step, mean and standard deviation over seeds.
pub type Band = (f64, f64, f64);

/// Mean and standard deviation over `curves` at `samples` evenly spaced steps, up to where the
/// shortest curve ends.
pub fn mean_and_spread(curves: &[Curve], samples: usize) -> Vec<Band> {
    let end = curves
        .iter()
        .filter_map(|c| c.points.last().map(|p| p.0))
        .fold(f64::INFINITY, f64::min);
    let start = curves
        .iter()
        .filter_map(|c| c.points.first().map(|p| p.0))
        .fold(f64::NEG_INFINITY, f64::max);
    if !end.is_finite() || !start.is_finite() || end < start || samples < 2 {
        return Vec::new();
    }
    (0..samples)
        .filter_map(|k| {
            let x = start + (end - start) * k as f64 / (samples - 1) as f64;
            let ys: Vec<f64> = curves.iter().filter_map(|c| c.at(x)).collect();
            if ys.is_empty() {
                return None;
            }
            let n = ys.len() as f64;
            let mean = ys.iter().sum::<f64>() / n;
            let var = ys.iter().map(|y| (y - mean).powi(2)).sum::<f64>() / n;
            Some((x, mean, var.sqrt()))
        })
        .collect()
}

const COLOURS: &[&str] = &[
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf",
];

/// Writes an SVG of each group's mean curve and spread band (`groups`: label and its seeds'
/// curves).
pub fn plot_learning_curves(
    groups: &[(String, Vec<Curve>)],
    y_label: &str,
    out: &Path,
) -> Result<(), TrainError> {
    let (w, h, left, right, top, bottom) = (720.0, 440.0, 70.0, 20.0, 30.0, 50.0);
    let series: Vec<(&String, Vec<Band>)> = groups
        .iter()
        .map(|(label, curves)| (label, mean_and_spread(curves, 200)))
        .collect();
    let all = series.iter().flat_map(|(_, s)| s.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for &(x, m, s) in all {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(m - s);
        y1 = y1.max(m + s);
    }
    if !x0.is_finite() {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    if y1 <= y0 {
        y1 = y0 + 1.0;
    }
    let pad = 0.05 * (y1 - y0);
    let (y0, y1) = (y0 - pad, y1 + pad);
    let px = |x: f64| left + (x - x0) / (x1 - x0) * (w - left - right);
    let py = |y: f64| h - bottom - (y - y0) / (y1 - y0) * (h - top - bottom);
    let mut svg = String::new();
    let _ = writeln!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(svg, r#"<rect width="{w}" height="{h}" fill="white"/>"#);
    // Axes with five ticks each.
    let _ = writeln!(
        svg,
        r#"<path d="M{left} {top} V{} H{}" stroke="black" fill="none"/>"#,
        h - bottom,
        w - right
    );
    for k in 0..=4 {
        let fx = x0 + (x1 - x0) * k as f64 / 4.0;
        let fy = y0 + (y1 - y0) * k as f64 / 4.0;
        let _ = writeln!(
            svg,
            r#"<text x="{:.1}" y="{}" text-anchor="middle">{}</text>"#,
            px(fx),
            h - bottom + 18.0,
            format_number(fx)
        );
        let _ = writeln!(
            svg,
            r##"<text x="{}" y="{:.1}" text-anchor="end">{}</text><path d="M{left} {:.1} H{}" stroke="#ddd"/>"##,
            left - 6.0,
            py(fy) + 4.0,
            format_number(fy),
            py(fy),
            w - right
        );
    }
    let _ = writeln!(
        svg,
        r#"<text x="{}" y="{}" text-anchor="middle">environment steps</text>"#,
        (left + w - right) / 2.0,
        h - 12.0
    );
    let _ = writeln!(
        svg,
        r#"<text transform="translate(16 {}) rotate(-90)" text-anchor="middle">{}</text>"#,
        (top + h - bottom) / 2.0,
        escape(y_label)
    );
    for (i, (label, s)) in series.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let n = groups[i].1.len();
        let _ = writeln!(
            svg,
            r#"<text x="{}" y="{}" fill="{colour}">{} ({n} seed{}{})</text>"#,
            left + 10.0,
            top + 14.0 + 16.0 * i as f64,
            escape(label),
            if n == 1 { "" } else { "s" },
            if s.is_empty() { ", no data" } else { "" }
        );
        if s.is_empty() {
            continue;
        }
        let mut band = String::new();
        for &(x, m, sd) in s.iter() {
            let _ = write!(band, "{:.1},{:.1} ", px(x), py(m + sd));
        }
        for &(x, m, sd) in s.iter().rev() {
            let _ = write!(band, "{:.1},{:.1} ", px(x), py(m - sd));
        }
        let _ = writeln!(
            svg,
            r#"<polygon points="{band}" fill="{colour}" fill-opacity="0.2"/>"#
        );
        let line: String = s
            .iter()
            .map(|&(x, m, _)| format!("{:.1},{:.1} ", px(x), py(m)))
            .collect();
        let _ = writeln!(
            svg,
            r#"<polyline points="{line}" fill="none" stroke="{colour}" stroke-width="2"/>"#
        );
    }
    svg.push_str("</svg>\n");
    std::fs::write(out, svg).map_err(|e| io_error(out, e))
}

fn format_number(v: f64) -> String {
    let a = v.abs();
    if a >= 1e6 {
        format!("{:.1}M", v / 1e6)
    } else if a >= 1e4 {
        format!("{:.0}k", v / 1e3)
    } else if a >= 100.0 {
        format!("{v:.0}")
    } else {
        format!("{v:.2}")
    }
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_spread_interpolate_between_seeds() {
        let a = Curve {
            points: vec![(0.0, 0.0), (10.0, 10.0)],
        };
        let b = Curve {
            points: vec![(0.0, 2.0), (10.0, 12.0), (20.0, 99.0)],
        };
        let s = mean_and_spread(&[a, b], 3);
        assert_eq!(s.len(), 3, "stops where the shorter run ends");
        assert!((s[1].0 - 5.0).abs() < 1e-12);
        assert!((s[1].1 - 6.0).abs() < 1e-12);
        assert!((s[1].2 - 1.0).abs() < 1e-12);
    }

    #[test]
    fn svg_has_a_line_and_band_per_group() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("curve.svg");
        let curve = Curve {
            points: vec![(0.0, 1.0), (5.0, 3.0), (10.0, 2.0)],
        };
        let groups = vec![
            ("mappo <a>".to_owned(), vec![curve.clone(), curve.clone()]),
            ("other".to_owned(), vec![curve]),
        ];
        plot_learning_curves(&groups, "episode_return", &out).unwrap();
        let svg = std::fs::read_to_string(&out).unwrap();
        assert_eq!(svg.matches("<polyline").count(), 2);
        assert_eq!(svg.matches("<polygon").count(), 2);
        assert!(svg.contains("mappo &lt;a&gt; (2 seeds)"));
        assert!(svg.contains("other (1 seed)"));
    }
}
