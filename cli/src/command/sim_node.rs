//! `hcswarm sim-node`: the bundled simulator as a Zenoh node for runtimes to drive.

use anyhow::{Context, Result};
use clap::Args;
use hcswarm_core::Task;
use hcswarm_sim::TaskConfig;
use hcswarm_sim_node::{SimNode, SimNodeConfig, SimNodeReport, StepMode};
use std::time::Duration;

#[derive(Args, Debug)]
pub struct SimNodeArgs {
    /// Task: predator-prey, rendezvous or navigation.
    #[arg(long, default_value = "navigation")]
    pub task: Task,
    /// Robots in the team.
    #[arg(long, default_value_t = 3)]
    pub agents: usize,
    /// Robot ids, comma-separated [default: robot-0, robot-1, ...].
    #[arg(long, value_delimiter = ',')]
    pub robots: Option<Vec<String>>,
    /// Seed of the episodes.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Episodes to run (0: until interrupted).
    #[arg(long, default_value_t = 1)]
    pub episodes: u64,
    /// Step on the wall clock, one tick per control period, instead of lock-step.
    #[arg(long)]
    pub real_time: bool,
    /// Lock-step: longest wait for a tick's wheel commands, ms (late robots hold still).
    #[arg(long, default_value_t = 1000)]
    pub tick_timeout_ms: u64,
    /// Longest wait for every robot's runtime to listen, s.
    #[arg(long, default_value_t = 30)]
    pub ready_timeout_s: u64,
    #[command(flatten)]
    pub zenoh: super::ZenohArgs,
}

pub fn run(args: SimNodeArgs) -> Result<()> {
    let task = TaskConfig::new(args.task, args.agents);
    let zenoh = args.zenoh.endpoints();
    let mut config = SimNodeConfig::new(&args.zenoh.swarm, task, zenoh);
    if let Some(robots) = args.robots {
        config.robots = robots;
    }
    config.seed = args.seed;
    config.episodes = (args.episodes > 0).then_some(args.episodes);
    config.ready_timeout = Duration::from_secs(args.ready_timeout_s);
    config.mode = if args.real_time {
        StepMode::RealTime
    } else {
        StepMode::LockStep {
            timeout: Duration::from_millis(args.tick_timeout_ms),
        }
    };
    let stop = super::stop_on_signals();
    let report = SimNode::run(config, &stop).context("running the simulator node")?;
    print_report(&report);
    Ok(())
}

/// The episodes table and the dropped-message count of a node's run.
pub fn print_report(report: &SimNodeReport) {
    println!("| episode | steps | success | collisions | late ticks |");
    println!("|---|---|---|---|---|");
    for e in &report.episodes {
        println!(
            "| {} | {} | {} | {} | {} |",
            e.episode, e.steps, e.success, e.collisions, e.late_ticks
        );
    }
    if report.dropped > 0 {
        println!("dropped {} malformed or late messages", report.dropped);
    }
}
