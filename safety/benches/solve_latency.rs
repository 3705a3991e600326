//! Safety-filter latency per robot versus neighbour count: p50 and p99 of full filter calls
//! whose QP is solved (the nominal command drives into the crowd, so constraints bind).
//!
//! Two scenes: `spread` puts neighbours 0.22-0.40 m away, where the filter drops most
//! constraints as unable to bind; `crowded` puts them 0.175-0.25 m away, facing outwards,
//! so every neighbour's constraint enters the QP.
//!
//! Run with: `cargo bench -p hcswarm-safety --bench solve_latency`

use hcswarm_core::{Point, pose, unit_vector};
use hcswarm_safety::{
    Arena, FilterStatus, NeighbourState, SafetyConfig, SafetyFilter, SafetyInput,
};
use std::time::Instant;

fn main() {
    let samples: usize = std::env::var("HCSWARM_BENCH_SAMPLES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20_000);
    println!(
        "| scene | neighbours | constraints | solved | p50 (us) | p99 (us) | mean iterations |"
    );
    println!("|---|---|---|---|---|---|---|");
    for (scene, count) in ["spread", "crowded"]
        .into_iter()
        .flat_map(|s| [0usize, 1, 5, 10, 20].map(move |n| (s, n)))
    {
        let mut filter = SafetyFilter::new(SafetyConfig::default());
        let mut times = Vec::with_capacity(samples);
        let mut iterations = 0u64;
        let mut solved = 0usize;
        let mut constraints = 0usize;
        for k in 0..samples {
            // Neighbours on a ring 0.22-0.40 m away, slightly different every sample.
            let jitter = (k % 97) as f32 * 0.001;
            let neighbours: Vec<NeighbourState> = (0..count)
                .map(|j| {
                    let angle = j as f32 * std::f32::consts::TAU / count.max(1) as f32 + jitter;
                    let (radius, heading) = if scene == "spread" {
                        (0.22 + 0.18 * ((j * 7 % 11) as f32 / 10.0), angle + j as f32)
                    } else {
                        (if j % 2 == 0 { 0.175 } else { 0.25 }, angle)
                    };
                    let p = unit_vector(angle) * radius;
                    NeighbourState::cooperative(pose(p.x, p.y, heading))
                })
                .collect();
            let input = SafetyInput {
                pose: pose(0.0, 0.0, jitter),
                nominal: unit_vector(0.3 + jitter) * 0.125,
                neighbours: &neighbours,
                obstacles: &[],
                // With no neighbour, a nearby wall makes the QP bind.
                arena: Some(Arena {
                    min: Point::new(-1.0, -1.0),
                    max: Point::new(0.12, 1.0),
                }),
                pose_age_margin_m: 0.0,
            };
            let start = Instant::now();
            let out = std::hint::black_box(filter.filter(std::hint::black_box(&input)));
            times.push(start.elapsed());
            if out.status == FilterStatus::Solved {
                solved += 1;
            }
            iterations += out.iterations as u64;
            constraints += out.constraints;
        }
        times.sort();
        let pct = |q: f64| -> f64 {
            let i = ((times.len() as f64 - 1.0) * q).round() as usize;
            times[i].as_secs_f64() * 1e6
        };
        println!(
            "| {scene} | {count} | {:.1} | {:.0}% | {:.1} | {:.1} | {:.1} |",
            constraints as f64 / samples as f64,
            100.0 * solved as f64 / samples as f64,
            pct(0.5),
            pct(0.99),
            iterations as f64 / samples as f64
        );
    }
}
