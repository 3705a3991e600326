//! `hcswarm sim`: episodes of one task with a built-in policy, figures and pictures.

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use hcswarm_core::Task;
use hcswarm_sim::{
    EpisodeStats, EvalReport, FilterCounts, LocalPolicy, OraclePolicy, RandomPolicy, Recording,
    TaskConfig, TeamPolicy, evaluate_recorded,
};
use std::path::{Path, PathBuf};

/// Built-in policies.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum BuiltinPolicy {
    /// The best scripted policy that sees only each robot's own observation.
    Local,
    /// A scripted team that sees the whole state and plans together.
    Oracle,
    /// Uniformly random actions.
    Random,
}

impl BuiltinPolicy {
    pub fn name(self) -> &'static str {
        match self {
            BuiltinPolicy::Local => "local",
            BuiltinPolicy::Oracle => "oracle",
            BuiltinPolicy::Random => "random",
        }
    }

    fn build(self, seed: u64) -> Box<dyn TeamPolicy> {
        match self {
            BuiltinPolicy::Local => Box::new(LocalPolicy::new()),
            BuiltinPolicy::Oracle => Box::new(OraclePolicy::new()),
            BuiltinPolicy::Random => Box::new(RandomPolicy::new(seed)),
        }
    }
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
    #[arg(long, value_enum, default_value_t = BuiltinPolicy::Local)]
    pub policy: BuiltinPolicy,
    /// Standard deviation of multiplicative wheel-speed noise (0 = off).
    #[arg(long, default_value_t = 0.0)]
    pub noise: f32,
    /// Standard deviation of the error on measured positions, m (0 = off).
    #[arg(long, default_value_t = 0.0)]
    pub pose_noise: f32,
    /// Robots observe poses this many control steps old.
    #[arg(long, default_value_t = 0)]
    pub latency: u32,
    /// Write the first episode as GIF, SVG trajectory and PNG last frame into this folder.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Side of the rendered pictures in pixels.
    #[arg(long, default_value_t = 360)]
    pub picture_size: u32,
    /// Also run every episode through each robot's safety filter, as robots run on the
    /// floor, and report both (the pictures show the filtered run).
    #[arg(long)]
    pub safety: bool,
    /// Print the figures as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Runs `episodes` episodes of a built-in policy from `seed` (the same starts for every
/// policy and either way), with or without each robot's safety filter, recording the first
/// when `record` is set.
pub fn evaluate(
    config: TaskConfig,
    policy: BuiltinPolicy,
    filtered: bool,
    episodes: usize,
    seed: u64,
    record: bool,
) -> Result<(EvalReport, Option<Recording>)> {
    let mut team = policy.build(seed);
    evaluate_recorded(
        team.as_mut(),
        policy.name(),
        config,
        episodes,
        seed,
        filtered,
        record,
    )
    .context("building the simulator")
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
    config.observation_noise_m = args.pose_noise;
    config.pose_latency_steps = args.latency;
    anyhow::ensure!(args.episodes > 0, "--episodes must be at least 1");
    let record = args.record.is_some();
    let mut runs = vec![(
        false,
        evaluate(
            config.clone(),
            args.policy,
            false,
            args.episodes,
            args.seed,
            record && !args.safety,
        )?,
    )];
    if args.safety {
        runs.push((
            true,
            evaluate(config, args.policy, true, args.episodes, args.seed, record)?,
        ));
    }
    if args.json {
        let rows: Vec<_> = runs
            .iter()
            .map(|(filtered, e)| {
                serde_json::json!({
                    "task": args.task,
                    "agents": args.agents,
                    "policy": args.policy.name(),
                    "safety": filtered,
                    "seed": args.seed,
                    "stats": e.0.stats,
                    "filter": e.0.filter,
                })
            })
            .collect();
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        println!("{TABLE_HEADER}");
        for (filtered, e) in &runs {
            let mut name = args.policy.name().to_owned();
            if *filtered {
                name.push_str(" + safety");
            }
            println!(
                "{}",
                table_row(
                    args.task,
                    args.agents,
                    &name,
                    &e.0.stats,
                    e.0.filter.as_ref()
                )
            );
        }
    }
    for (_, e) in &runs {
        if let (Some(dir), Some(rec)) = (&args.record, &e.1) {
            let name = format!("{}-{}", args.task, args.agents);
            for path in write_pictures(rec, dir, &name, args.picture_size)? {
                eprintln!("wrote {}", path.display());
            }
        }
    }
    Ok(())
}

/// Header of [`table_row`]'s table.
pub const TABLE_HEADER: &str = "| task | N | policy | episodes | steps to complete | success | collisions/episode | interventions/episode | sidesteps/episode | brakes/episode |\n|---|---|---|---|---|---|---|---|---|---|";

/// One Markdown table row of figures.
pub fn table_row(
    task: Task,
    agents: usize,
    policy: &str,
    s: &EpisodeStats,
    filter: Option<&FilterCounts>,
) -> String {
    let per_episode = |count: u64| format!("{:.1}", count as f64 / s.episodes.max(1) as f64);
    let (interventions, sidesteps, brakes) = match filter {
        Some(f) => (
            per_episode(f.interventions),
            per_episode(f.sidesteps),
            per_episode(f.brakes),
        ),
        None => ("-".into(), "-".into(), "-".into()),
    };
    format!(
        "| {task} | {agents} | {policy} | {} | {:.1} ± {:.1} | {:.0}% | {:.2} | {interventions} | {sidesteps} | {brakes} |",
        s.episodes,
        s.steps_mean,
        s.steps_std_error,
        100.0 * s.success_rate,
        s.collisions_mean
    )
}
