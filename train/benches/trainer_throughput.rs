//! End-to-end trainer throughput (rollout on the batched simulator + the algorithm's update)
//! with the default configuration. Environment variables choose the settings:
//! `HCSWARM_BENCH_UPDATES` timed updates per setting (default 5), `HCSWARM_BENCH_TASKS` tasks
//! (default rendezvous,navigation), `HCSWARM_BENCH_AGENTS` team sizes (default 3,5,10),
//! `HCSWARM_BENCH_ALGOS` algorithms (default mappo,happo,hcmarl), `HCSWARM_BENCH_THREADS`
//! gradient threads (default 1,2), `HCSWARM_BENCH_SAFETY` filter in the loop (default off,on),
//! `HCSWARM_BENCH_CONSENSUS` HC-MARL's `[consensus]` settings other than the defaults, as TOML
//! lines separated by `;` (e.g. `hidden = 32; minibatches = 8`).

use burn::tensor::Device;
use hcswarm_core::Task;
use hcswarm_train::config::Algorithm;
use hcswarm_train::{TrainConfig, Trainer};

/// The allocator the `hcswarm` binary trains with.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn list(name: &str, default: &str) -> Vec<String> {
    std::env::var(name)
        .unwrap_or(default.into())
        .split(',')
        .map(str::to_owned)
        .collect()
}

fn main() {
    let updates: usize = std::env::var("HCSWARM_BENCH_UPDATES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5);
    let consensus: hcswarm_train::config::ConsensusConfig = toml::from_str(
        &std::env::var("HCSWARM_BENCH_CONSENSUS")
            .unwrap_or_default()
            .replace(';', "\n"),
    )
    .expect("HCSWARM_BENCH_CONSENSUS: [consensus] settings as TOML lines separated by ;");
    println!(
        "| algorithm | task | N | threads | filter in the loop | agent-steps/s | env-steps/s | rollout share | update (s) | rollout (s) | builders (s) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    for task in list("HCSWARM_BENCH_TASKS", "rendezvous,navigation") {
        let task: Task = task.parse().expect("a task name");
        for agents in list("HCSWARM_BENCH_AGENTS", "3,5,10") {
            let agents: usize = agents.parse().expect("a team size");
            for algo in list("HCSWARM_BENCH_ALGOS", "mappo,happo,hcmarl") {
                let algo: Algorithm = algo.parse().expect("an algorithm");
                for threads in list("HCSWARM_BENCH_THREADS", "1,2") {
                    let threads: usize = threads.parse().expect("a thread count");
                    for safety in list("HCSWARM_BENCH_SAFETY", "off,on") {
                        let safety_in_loop = safety == "on";
                        let config = TrainConfig {
                            algo,
                            task,
                            agents,
                            threads,
                            steps: u64::MAX / 2,
                            safety_in_loop,
                            consensus: consensus.clone(),
                            ..TrainConfig::default()
                        };
                        let mut trainer = Trainer::new(config, Device::flex().autodiff()).unwrap();
                        trainer.step().unwrap();
                        let (mut steps, mut rollout, mut update, mut builders) =
                            (0u64, 0.0, 0.0, 0.0);
                        for _ in 0..updates {
                            let m = trainer.step().unwrap();
                            steps += (trainer.config().batch_env_steps()) as u64;
                            rollout += m.rollout_s;
                            update += m.update_s;
                            builders += if m.builder_s.is_finite() {
                                m.builder_s
                            } else {
                                0.0
                            };
                        }
                        let secs = rollout + update;
                        println!(
                            "| {} | {task} | {agents} | {threads} | {safety} | {:.3e} | {:.3e} | {:.0} % | {:.3} | {:.3} | {:.3} |",
                            algo.name(),
                            (steps * agents as u64) as f64 / secs,
                            steps as f64 / secs,
                            100.0 * rollout / secs,
                            update / updates as f64,
                            rollout / updates as f64,
                            builders / updates as f64
                        );
                    }
                }
            }
        }
    }
}
