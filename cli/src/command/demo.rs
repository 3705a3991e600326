//! `hcswarm demo`: the demo swarm on the bundled simulator.
//!
//! Today the demo drives each task's team with the scripted local policy, filtered by each
//! robot's safety filter, inside the simulator process, prints steps to complete, and writes
//! a GIF, a trajectory SVG and a PNG of each task. It grows into the full swarm (simulator node, policy server with the
//! bundled models, one runtime per robot, all over Zenoh) as those parts land.

use super::sim::{BuiltinPolicy, TABLE_HEADER, evaluate, table_row, write_pictures};
use anyhow::Result;
use clap::Args;
use hcswarm_core::Task;
use hcswarm_sim::TaskConfig;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Folder for the pictures and `summary.json`.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Robots per team.
    #[arg(long, default_value_t = 5)]
    pub agents: usize,
    /// Episodes per task.
    #[arg(long, default_value_t = 5)]
    pub episodes: usize,
    /// Seed of the first episode.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Side of the pictures in pixels.
    #[arg(long, default_value_t = 360)]
    pub picture_size: u32,
}

pub fn run(args: DemoArgs) -> Result<()> {
    anyhow::ensure!(args.episodes > 0, "--episodes must be at least 1");
    println!(
        "hcswarm demo: {} robots per team, the scripted local policy through each robot's safety filter, bundled simulator",
        args.agents
    );
    println!("{TABLE_HEADER}");
    let mut summary = Vec::new();
    let mut pictures = Vec::new();
    for task in Task::ALL {
        let config = TaskConfig::new(task, args.agents);
        let evaluation = evaluate(
            config,
            BuiltinPolicy::Local,
            true,
            args.episodes,
            args.seed,
            true,
        )?;
        println!(
            "{}",
            table_row(
                task,
                args.agents,
                "local + safety",
                &evaluation.stats,
                evaluation.filter.as_ref()
            )
        );
        let stats = evaluation.stats;
        if let Some(rec) = evaluation.recording {
            pictures.extend(write_pictures(
                &rec,
                &args.out,
                &format!("{task}-{}", args.agents),
                args.picture_size,
            )?);
        }
        summary.push(serde_json::json!({ "task": task, "agents": args.agents, "policy": "local", "safety": true, "stats": stats, "filter": evaluation.filter }));
    }
    let path = args.out.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)?)?;
    pictures.push(path);
    for p in pictures {
        println!("wrote {}", p.display());
    }
    Ok(())
}
