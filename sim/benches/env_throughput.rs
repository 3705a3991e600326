//! Batched-environment throughput: env-steps/s for N = 3, 5, 10 and B = 1, 64, 1024.
//!
//! Run with: `cargo bench -p hcswarm-sim --bench env_throughput`
//! (set `HCSWARM_BENCH_SECONDS` to change the time per cell; default 2 s).

use hcswarm_core::Task;
use hcswarm_sim::{BatchedEnv, TaskConfig};
use std::time::{Duration, Instant};

fn main() {
    let seconds: f64 = std::env::var("HCSWARM_BENCH_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2.0);
    let tasks: Vec<Task> = match std::env::var("HCSWARM_BENCH_TASK") {
        Ok(t) => vec![t.parse().expect("task name")],
        Err(_) => Task::ALL.to_vec(),
    };
    println!("threads: {}", rayon::current_num_threads());
    println!("| task | N | B | env-steps/s | agent-steps/s |");
    println!("|---|---|---|---|---|");
    for task in tasks {
        for n in [3, 5, 10] {
            for b in [1, 64, 1024] {
                let mut env = BatchedEnv::new(TaskConfig::new(task, n), b, 1).unwrap();
                // Deterministic, varied actions.
                let actions: Vec<f32> = (0..b * n * 2)
                    .map(|i| ((i * 7919 % 2001) as f32 / 1000.0) - 1.0)
                    .collect();
                for _ in 0..10 {
                    env.step(&actions).unwrap();
                }
                let start = Instant::now();
                let mut steps = 0u64;
                while start.elapsed() < Duration::from_secs_f64(seconds) {
                    for _ in 0..10 {
                        env.step(&actions).unwrap();
                    }
                    steps += 10;
                }
                let rate = (steps * b as u64) as f64 / start.elapsed().as_secs_f64();
                println!(
                    "| {task} | {n} | {b} | {rate:.3e} | {:.3e} |",
                    rate * n as f64
                );
            }
        }
    }
}
