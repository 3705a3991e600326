//! End-to-end trainer throughput (rollout on the batched simulator + PPO update) with the
//! default configuration, for 3, 5 and 10 robots. `HCSWARM_BENCH_UPDATES` sets the timed
//! updates per setting (default 5), `HCSWARM_BENCH_TASKS` a comma-separated task list
//! (default rendezvous,navigation). Each setting runs without and with the safety filter in
//! the loop (`safety_in_loop`).

use burn::tensor::Device;
use hcswarm_core::Task;
use hcswarm_train::{TrainConfig, Trainer};

fn main() {
    let updates: usize = std::env::var("HCSWARM_BENCH_UPDATES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5);
    let tasks = std::env::var("HCSWARM_BENCH_TASKS").unwrap_or("rendezvous,navigation".into());
    println!(
        "| task | N | filter in the loop | agent-steps/s | env-steps/s | rollout share | update (s) |"
    );
    println!("|---|---|---|---|---|---|---|");
    for task in tasks.split(',') {
        let task: Task = task.parse().expect("a task name");
        for (agents, safety_in_loop) in [3, 5, 10].into_iter().flat_map(|n| [(n, false), (n, true)])
        {
            let config = TrainConfig {
                task,
                agents,
                steps: u64::MAX / 2,
                safety_in_loop,
                ..TrainConfig::default()
            };
            let mut trainer = Trainer::new(config, Device::flex().autodiff()).unwrap();
            trainer.step().unwrap();
            let (mut steps, mut rollout, mut update) = (0u64, 0.0, 0.0);
            for _ in 0..updates {
                let m = trainer.step().unwrap();
                steps += (trainer.config().batch_env_steps()) as u64;
                rollout += m.rollout_s;
                update += m.update_s;
            }
            let secs = rollout + update;
            println!(
                "| {task} | {agents} | {} | {:.3e} | {:.3e} | {:.0} % | {:.3} |",
                if safety_in_loop { "on" } else { "off" },
                (steps * agents as u64) as f64 / secs,
                steps as f64 / secs,
                100.0 * rollout / secs,
                update / updates as f64
            );
        }
    }
}
