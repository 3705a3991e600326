//! `hcswarm sim`: episodes of one task with a built-in policy, figures and pictures.

use super::safe_team::SafeTeam;
use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use hcswarm_core::Task;
use hcswarm_safety::{Arena, SafetyConfig};
use hcswarm_sim::{
    Env, EpisodeInfo, EpisodeStats, HeuristicPolicy, RandomPolicy, Recording, TaskConfig,
    TeamPolicy, run_episode,
};
use std::path::{Path, PathBuf};

/// Built-in policies.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum BuiltinPolicy {
    /// The scripted per-task controller (a sanity baseline).
    Heuristic,
    /// Uniformly random actions.
    Random,
}

#[derive(Args, Debug)]
pub struct SimArgs {
    /// Task: predator-prey, rendezvous or navigation.
    #[arg(long, default_value = "rendezvous")]
    pub task: Task,
    /// Robots in the team.
    #[arg(long, default_value_t = 3)]
    pub agents: usize,
    /// Episodes to run.
    #[arg(long, default_value_t = 10)]
    pub episodes: usize,
    /// Seed of the first episode's starts; the run is reproducible for a seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Policy driving the robots.
    #[arg(long, value_enum, default_value_t = BuiltinPolicy::Heuristic)]
    pub policy: BuiltinPolicy,
    /// Standard deviation of multiplicative wheel-speed noise (0 = off).
    #[arg(long, default_value_t = 0.0)]
    pub noise: f32,
    /// Write the first episode as GIF, SVG trajectory and PNG last frame into this folder.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Side of the rendered pictures in pixels.
    #[arg(long, default_value_t = 360)]
    pub picture_size: u32,
    /// Pass every action through each robot's safety filter, as the robot runtime does.
    #[arg(long)]
    pub safety: bool,
    /// Print the figures as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Runs `episodes` episodes and returns their figures, and the first one's recording.
pub fn evaluate(
    config: TaskConfig,
    policy: BuiltinPolicy,
    safety: bool,
    episodes: usize,
    seed: u64,
    record: bool,
) -> Result<(EpisodeStats, Vec<EpisodeInfo>, Option<Recording>)> {
    let mut env = Env::new(config, seed).context("building the simulator")?;
    let mut policy: Box<dyn TeamPolicy> = match policy {
        BuiltinPolicy::Heuristic => Box::new(HeuristicPolicy::new()),
        BuiltinPolicy::Random => Box::new(RandomPolicy::new(seed)),
    };
    if safety {
        let c = env.config();
        let safety_config = SafetyConfig {
            body_radius_m: c.calibration.body_radius_m,
            projection_distance_m: c.projection_distance_m,
            max_speed: c.calibration.top_speed(),
            ..SafetyConfig::default()
        };
        let arena = Arena::square(c.arena_half_extent_m);
        policy = Box::new(SafeTeam::new(
            policy,
            safety_config,
            env.world().obstacles.clone(),
            arena,
        ));
    }
    let mut recording = record.then(|| Recording::new(&env));
    let mut infos = Vec::with_capacity(episodes);
    for episode in 0..episodes {
        let rec = if episode == 0 {
            recording.as_mut()
        } else {
            None
        };
        infos.push(run_episode(&mut env, policy.as_mut(), rec));
    }
    Ok((EpisodeStats::from_episodes(&infos), infos, recording))
}

/// Writes `NAME.gif`, `NAME-trajectory.svg` and `NAME-last.png` under `dir`.
pub fn write_pictures(
    recording: &Recording,
    dir: &Path,
    name: &str,
    size: u32,
) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut written = Vec::new();
    let mut write = |file: String, bytes: &[u8]| -> Result<()> {
        let path = dir.join(file);
        std::fs::write(&path, bytes).with_context(|| format!("writing {}", path.display()))?;
        written.push(path);
        Ok(())
    };
    let every = (recording.frames.len() / 120).max(1);
    let gif = recording.gif(size, every, 20).context("encoding the GIF")?;
    write(format!("{name}.gif"), &gif)?;
    if let Some(svg) = recording.trajectory_svg() {
        write(format!("{name}-trajectory.svg"), svg.as_bytes())?;
    }
    let last = recording.frames.len().saturating_sub(1);
    if let Some(png) = recording.frame_png(last, size) {
        write(format!("{name}-last.png"), &png)?;
    }
    Ok(written)
}

pub fn run(args: SimArgs) -> Result<()> {
    let mut config = TaskConfig::new(args.task, args.agents);
    config.actuation_noise = args.noise;
    anyhow::ensure!(args.episodes > 0, "--episodes must be at least 1");
    let (stats, _, recording) = evaluate(
        config,
        args.policy,
        args.safety,
        args.episodes,
        args.seed,
        args.record.is_some(),
    )?;
    if args.json {
        let report = serde_json::json!({
            "task": args.task,
            "agents": args.agents,
            "policy": format!("{:?}", args.policy).to_lowercase(),
            "safety": args.safety,
            "seed": args.seed,
            "stats": stats,
        });
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "| task | N | policy | episodes | steps to complete | success | collisions/episode |"
        );
        println!("|---|---|---|---|---|---|---|");
        let mut name = format!("{:?}", args.policy).to_lowercase();
        if args.safety {
            name.push_str(" + safety");
        }
        println!("{}", table_row(args.task, args.agents, &name, &stats));
    }
    if let (Some(dir), Some(rec)) = (&args.record, &recording) {
        let name = format!("{}-{}", args.task, args.agents);
        for path in write_pictures(rec, dir, &name, args.picture_size)? {
            eprintln!("wrote {}", path.display());
        }
    }
    Ok(())
}

/// One Markdown table row of figures.
pub fn table_row(task: Task, agents: usize, policy: &str, s: &EpisodeStats) -> String {
    format!(
        "| {task} | {agents} | {policy} | {} | {:.1} ± {:.1} | {:.0}% | {:.2} |",
        s.episodes,
        s.steps_mean,
        s.steps_std_error,
        100.0 * s.success_rate,
        s.collisions_mean
    )
}
