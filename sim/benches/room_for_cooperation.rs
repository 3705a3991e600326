//! Room for cooperation: for each task and N = 3, 5, 10, the best scripted policy that
//! sees only its own observation ([`LocalPolicy`]) against a scripted oracle that sees the
//! whole state ([`OraclePolicy`]), both through each robot's safety filter, on the same
//! seeded starts. docs/results/REPORT.md, "Simulator", quotes its table.
//!
//! Run with: `cargo bench -p hcswarm-sim --bench room_for_cooperation`
//! (`HCSWARM_BENCH_EPISODES`, default 100; `HCSWARM_BENCH_TASK` for one task;
//! `HCSWARM_BENCH_AGENTS` for one team size).

use hcswarm_core::Task;
use hcswarm_safety::SafetyConfig;
use hcswarm_sim::{
    Env, EpisodeInfo, EpisodeStats, LocalPolicy, OraclePolicy, SafeTeam, TaskConfig, TeamPolicy,
    run_episode,
};
use std::time::Instant;

fn main() {
    let episodes: usize = env_or("HCSWARM_BENCH_EPISODES", 100);
    let tasks: Vec<Task> = match std::env::var("HCSWARM_BENCH_TASK") {
        Ok(t) => vec![t.parse().expect("task name")],
        Err(_) => Task::ALL.to_vec(),
    };
    let sizes: Vec<usize> = match std::env::var("HCSWARM_BENCH_AGENTS") {
        Ok(n) => vec![n.parse().expect("team size")],
        Err(_) => vec![3, 5, 10],
    };
    println!(
        "| task | N | local: steps | local: success | oracle: steps | oracle: success | oracle needs | collisions (local, oracle) | sidesteps per episode (local, oracle) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for task in tasks {
        for &n in &sizes {
            let started = Instant::now();
            let (local, local_side) = run(task, n, episodes, Box::new(LocalPolicy::new()));
            let (oracle, oracle_side) = run(task, n, episodes, Box::new(OraclePolicy::new()));
            println!(
                "| {task} | {n} | {:.1} ± {:.1} | {:.0} % | {:.1} ± {:.1} | {:.0} % | {:+.0} % steps | {:.2}, {:.2} | {local_side:.1}, {oracle_side:.1} |",
                local.steps_mean,
                local.steps_std_error,
                100.0 * local.success_rate,
                oracle.steps_mean,
                oracle.steps_std_error,
                100.0 * oracle.success_rate,
                100.0 * (oracle.steps_mean / local.steps_mean - 1.0),
                local.collisions_mean,
                oracle.collisions_mean,
            );
            eprintln!("{task} N={n}: {:.1} s", started.elapsed().as_secs_f64());
        }
    }
}

/// Episodes of `policy` through the filter on seeds 0..episodes; statistics and sidesteps
/// per episode.
fn run(task: Task, n: usize, episodes: usize, policy: Box<dyn TeamPolicy>) -> (EpisodeStats, f64) {
    let mut team = SafeTeam::new(policy, SafetyConfig::default());
    let infos: Vec<EpisodeInfo> = (0..episodes as u64)
        .map(|seed| {
            let mut env = Env::new(TaskConfig::new(task, n), seed).expect("default config");
            run_episode(&mut env, &mut team, None)
        })
        .collect();
    (
        EpisodeStats::from_episodes(&infos),
        team.filter.counts.sidesteps as f64 / episodes as f64,
    )
}

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}
