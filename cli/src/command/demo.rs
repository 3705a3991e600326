//! `hcswarm demo`: the demo swarm on the bundled simulator.
//!
//! By default the whole stack runs, on loopback, in this process: the simulator node
//! (lock-step, or real time with `--real-time`), a policy server serving the bundled model
//! for the task, and one runtime per robot with its own safety filter, each with its own
//! Zenoh session (a team of more than 10 shares one, as `hcswarm runtime --robots` does),
//! composed by `hcswarm_stack`. It prints each episode and a summary (steps to complete,
//! collisions, filter interventions, per-stage latency), writes a GIF, a trajectory SVG and a
//! PNG of the first episode, and exits non-zero with the reason when an episode was not
//! completed.
//!
//! `--in-process` keeps the single-process run: the scripted local policy through each
//! robot's filter on every task, no Zenoh.

use super::sim::{BuiltinPolicy, TABLE_HEADER, evaluate, table_row, write_pictures};
use anyhow::{Context, Result, bail};
use clap::Args;
use hcswarm_core::{EpisodeMsg, SimStateMsg, StageLatency, Task};
use hcswarm_sim::{Env, Frame, Recording, TaskConfig};
use hcswarm_sim_node::SimNodeReport;
use hcswarm_stack::{StackBuilder, StackReport};
use hcswarm_view::ViewConfig;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::Duration;

#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Task of the swarm demo.
    #[arg(long, default_value = "navigation")]
    pub task: Task,
    /// Robots in the team [default: as the bundle was trained, 3].
    #[arg(long)]
    pub agents: Option<usize>,
    /// Bundle directory to serve [default: the newest bundled `mappo-TASK-3` in --models].
    #[arg(long)]
    pub bundle: Option<PathBuf>,
    /// Folder of the bundled models.
    #[arg(long, default_value = "models")]
    pub models: PathBuf,
    /// Episodes to run [default: 1; with --view, until interrupted].
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Seed of the first episode.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Step on the wall clock (10 Hz) instead of as fast as lock-step allows.
    #[arg(long)]
    pub real_time: bool,
    /// Longest wait for an action before a robot stops for the tick, ms [default: 1000 in
    /// lock-step, where nothing else waits; 50 in real time, half the control period].
    #[arg(long)]
    pub action_deadline_ms: Option<u64>,
    /// The single-process demo instead: the local policy through the filter, every task.
    #[arg(long)]
    pub in_process: bool,
    /// Robots per team of the single-process demo.
    #[arg(long, default_value_t = 5)]
    pub in_process_agents: usize,
    /// Folder for the pictures and `summary.json`.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Side of the pictures in pixels.
    #[arg(long, default_value_t = 360)]
    pub picture_size: u32,
    /// Watch it live in the browser: real time, the page served on --view-http, model
    /// control from the page (every bundled model of the task and team size is in the policy
    /// server's repository), and the page kept up until SIGINT.
    #[arg(long)]
    pub view: bool,
    /// HTTP address of the --view page.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub view_http: std::net::SocketAddr,
    /// Record every message of the run into this MCAP file (`hcswarm replay`).
    #[arg(long)]
    pub record: Option<PathBuf>,
}

pub fn run(mut args: DemoArgs) -> Result<()> {
    anyhow::ensure!(args.episodes != Some(0), "--episodes must be at least 1");
    if args.in_process {
        anyhow::ensure!(
            !args.view && args.record.is_none(),
            "--view and --record watch the swarm over Zenoh: leave out --in-process"
        );
        return run_in_process(&args);
    }
    if args.view {
        args.real_time = true;
    }
    run_stack(&args)
}

/// Every other bundled model of `task` for a team of `agents` (`NAME-TASK-AGENTS/VERSION`,
/// every version), for the view's model panel.
fn other_bundles(args: &DemoArgs, served: &Path, agents: usize) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(&args.models) else {
        return Vec::new();
    };
    let suffix = format!("-{}-{agents}", args.task);
    let mut found = Vec::new();
    for entry in entries.filter_map(|e| e.ok()) {
        let name = entry.file_name();
        if !name.to_str().is_some_and(|n| n.ends_with(&suffix)) {
            continue;
        }
        let Ok(versions) = std::fs::read_dir(entry.path()) else {
            continue;
        };
        for v in versions.filter_map(|e| e.ok()) {
            let dir = v.path();
            if dir.join("manifest.json").exists()
                && dir.canonicalize().ok() != served.canonicalize().ok()
            {
                found.push(dir);
            }
        }
    }
    found.sort();
    found
}

/// The bundle to serve for `task`: `--bundle`, or the newest version of `mappo-TASK-3`.
fn pick_bundle(args: &DemoArgs) -> Result<PathBuf> {
    if let Some(b) = &args.bundle {
        return Ok(b.clone());
    }
    let mut roots = vec![args.models.clone()];
    // Run from elsewhere than the repository: the models the binary was built with.
    roots.push(Path::new(env!("CARGO_MANIFEST_DIR")).join("../models"));
    for root in roots {
        let dir = root.join(format!("mappo-{}-3", args.task));
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        let newest = entries
            .filter_map(|e| e.ok())
            .filter_map(|e| {
                let v: u64 = e.file_name().to_str()?.parse().ok()?;
                e.path()
                    .join("manifest.json")
                    .exists()
                    .then_some((v, e.path()))
            })
            .max_by_key(|(v, _)| *v);
        if let Some((_, path)) = newest {
            return Ok(path);
        }
    }
    bail!(
        "no bundled model for {} in {} (pass --bundle DIR, or --in-process for the scripted demo)",
        args.task,
        args.models.display()
    )
}

/// The bundle to serve, its manifest, and the task for the team it is served to (by
/// default as the bundle was trained, 3 robots where it does not say).
fn served(args: &DemoArgs) -> Result<(PathBuf, hcswarm_bundle::Manifest, TaskConfig)> {
    let bundle = pick_bundle(args)?;
    let manifest = hcswarm_bundle::read_bundle(&bundle)
        .with_context(|| format!("reading bundle {}", bundle.display()))?
        .manifest;
    if manifest.task != args.task {
        bail!(
            "bundle {} was trained on {}, not {}",
            bundle.display(),
            manifest.task,
            args.task
        );
    }
    let agents = args
        .agents
        .or_else(|| {
            manifest
                .hyperparameters
                .get("agents")
                .and_then(|v| v.as_u64())
                .map(|v| v as usize)
        })
        .unwrap_or(3);
    let task = TaskConfig::new(args.task, agents);
    // Refused once, here, with the flags' words.
    task.validate()
        .with_context(|| format!("{agents} robots on {}", args.task))?;
    Ok((bundle, manifest, task))
}

fn run_stack(args: &DemoArgs) -> Result<()> {
    let (bundle, manifest, task) = served(args)?;
    let agents = task.n_agents;
    let episodes = match (args.episodes, args.view) {
        (Some(n), _) => Some(n as u64),
        (None, true) => None,
        (None, false) => Some(1),
    };
    let signals = args.view.then(super::stop_on_signals);
    let mut builder = StackBuilder::new("demo", task.clone())
        .bundle(&bundle)
        .admin_token("demo")
        .real_time(args.real_time)
        .seed(args.seed)
        .episodes(episodes)
        .keep_first_episode(true)
        .on_episode(print_episode);
    if let Some(ms) = args.action_deadline_ms {
        builder = builder.action_deadline(Duration::from_millis(ms));
    }
    if let Some(path) = &args.record {
        builder = builder.record(path);
    }
    if let Some(signals) = &signals {
        // The page can swap between every bundled model of the task.
        let mut view = ViewConfig::new("demo");
        view.http = args.view_http;
        builder = builder
            .upload(other_bundles(args, &bundle, agents))
            .view(view)
            .world_stop(signals.clone());
    }
    let mut stack = builder.start().context("starting the swarm")?;
    println!(
        "hcswarm demo: {agents} robots on {}, bundle {}/{} served over Zenoh on {}, one runtime and safety filter per robot, {}",
        args.task,
        manifest.name,
        manifest.version,
        stack.hub_endpoint(),
        if args.real_time {
            "real time"
        } else {
            "lock-step"
        }
    );
    if let Some(url) = stack.view_url() {
        println!("{url}");
        println!(
            "the live view is at {url} ({}; SIGINT to stop)",
            match episodes {
                Some(n) => format!("{n} episodes, then the page stays up"),
                None => "episodes until interrupted".to_owned(),
            }
        );
    }
    let node = stack.wait_world();
    if let (Some(url), Some(signals), Some(_)) = (stack.view_url(), &signals, episodes) {
        println!("the episodes are done; the view stays at {url} until SIGINT");
        while !signals.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    let report = stack.shutdown()?;
    let node = node.context("running the simulator node")?;
    for outcome in &report.robots {
        if let Err(e) = &outcome.result {
            eprintln!("{}'s runtime failed: {e}", outcome.robot);
        }
    }
    if let (Some(summary), Some(path)) = (&report.recording, &args.record) {
        println!(
            "recorded {} messages on {} channels into {}",
            summary.messages,
            summary.channels.len(),
            path.display()
        );
    }
    print_summary(&report, &node);
    write_outputs(args, &task, &manifest, &report, &node)?;
    if let Some(wanted) = episodes
        && (node.episodes.len() as u64) < wanted
    {
        bail!("only {} of {wanted} episodes ran", node.episodes.len());
    }
    let completed = node.episodes.iter().filter(|e| e.success).count();
    if completed < node.episodes.len() {
        bail!(
            "{} of {} episodes were not completed within the episode limit",
            node.episodes.len() - completed,
            node.episodes.len()
        );
    }
    Ok(())
}

fn print_episode(msg: &EpisodeMsg) {
    println!(
        "episode {}: {} in {} steps, {} collisions, {} late ticks",
        msg.episode,
        if msg.success {
            "completed"
        } else {
            "NOT completed"
        },
        msg.steps,
        msg.collisions,
        msg.late_ticks
    );
}

/// The table of the run, the message accounting and every robot's per-stage latency.
fn print_summary(report: &StackReport, node: &SimNodeReport) {
    println!();
    println!(
        "| episodes | completed | steps to complete (mean) | collisions | late ticks | robot-ticks | filter interventions | stopped robot-ticks | wall time |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    let completed = node.episodes.iter().filter(|e| e.success).count();
    let mean_steps = if node.episodes.is_empty() {
        "-".to_owned()
    } else {
        let sum: f64 = node.episodes.iter().map(|e| f64::from(e.steps)).sum();
        format!("{:.1}", sum / node.episodes.len() as f64)
    };
    let collisions: u32 = node.episodes.iter().map(|e| e.collisions).sum();
    println!(
        "| {} | {completed} | {mean_steps} | {collisions} | {} | {} | {} | {} | {:.1} s |",
        node.episodes.len(),
        node.late_ticks,
        report.robot_ticks(),
        report.interventions(),
        report.stopped_ticks(),
        report.world_wall.unwrap_or_default().as_secs_f64()
    );
    if let Some(messages) = &report.messages {
        println!();
        println!("{messages}");
    }
    println!();
    println!("Per-stage latency, p50 / p99 / max (us), over every robot's loop:");
    for (robot, status) in &report.statuses {
        let line: Vec<String> = status
            .latency
            .iter()
            .map(|s: &StageLatency| {
                format!(
                    "{} {:.0}/{:.0}/{:.0}",
                    s.stage, s.p50_us, s.p99_us, s.max_us
                )
            })
            .collect();
        println!("  {robot}: {}", line.join(", "));
    }
}

/// The first episode's pictures and `summary.json` under `--out`.
fn write_outputs(
    args: &DemoArgs,
    task: &TaskConfig,
    manifest: &hcswarm_bundle::Manifest,
    report: &StackReport,
    node: &SimNodeReport,
) -> Result<()> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let mut written = Vec::new();
    if let Some(recording) = recording_of(task, args.seed, &report.first_episode) {
        written.extend(write_pictures(
            &recording,
            &args.out,
            &format!("{}-{}-stack", args.task, task.n_agents),
            args.picture_size,
        )?);
    }
    let messages = report.messages.clone().unwrap_or_default();
    let summary = serde_json::json!({
        "task": args.task,
        "agents": task.n_agents,
        "bundle": format!("{}/{}", manifest.name, manifest.version),
        "mode": if args.real_time { "real-time" } else { "lock-step" },
        "episodes": node.episodes.iter().map(|e| serde_json::json!({
            "episode": e.episode, "steps": e.steps, "success": e.success,
            "collisions": e.collisions, "late_ticks": e.late_ticks,
        })).collect::<Vec<_>>(),
        "robot_ticks": report.robot_ticks(),
        "interventions": report.interventions(),
        "stopped_robot_ticks": report.stopped_ticks(),
        "messages": {
            "observations_sent": messages.observations_sent,
            "received_by_server": messages.received,
            "dropped_by_server": &messages.dropped,
            "answered": messages.answered,
            "late_answers": messages.late_answers,
        },
        "latency": report.statuses.iter().map(|(r, s)| (r.clone(), s.latency.clone())).collect::<BTreeMap<_, _>>(),
        "wall_s": report.world_wall.unwrap_or_default().as_secs_f64(),
    });
    let path = args.out.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)?)?;
    written.push(path);
    for p in written {
        println!("wrote {}", p.display());
    }
    Ok(())
}

/// The first episode as a [`Recording`], from the simulator's published states.
fn recording_of(task: &TaskConfig, seed: u64, frames: &[SimStateMsg]) -> Option<Recording> {
    let env = Env::new(task.clone(), seed).ok()?;
    let mut recording = Recording::new(&env);
    recording.target = frames.first()?.target;
    let mut collisions = 0;
    for s in frames {
        collisions += s.robot_contacts + s.obstacle_contacts;
        recording.frames.push(Frame {
            step: s.step,
            robots: s.poses.clone(),
            prey: s.prey,
            collisions,
        });
    }
    // The start, from the environment the node began with.
    recording.frames.insert(
        0,
        Frame {
            step: 0,
            robots: env.world().robots.iter().map(|r| r.pose).collect(),
            prey: env.prey().map(|p| p.position),
            collisions: 0,
        },
    );
    Some(recording)
}

fn run_in_process(args: &DemoArgs) -> Result<()> {
    let agents = args.in_process_agents;
    println!(
        "hcswarm demo --in-process: {agents} robots per team, the scripted local policy through each robot's safety filter, bundled simulator"
    );
    println!("{TABLE_HEADER}");
    let mut summary = Vec::new();
    let mut pictures = Vec::new();
    for task in Task::ALL {
        let config = TaskConfig::new(task, agents);
        let (report, recording) = evaluate(
            config,
            BuiltinPolicy::Local,
            true,
            args.episodes.unwrap_or(1),
            args.seed,
            true,
        )?;
        println!(
            "{}",
            table_row(
                task,
                agents,
                "local + safety",
                &report.stats,
                report.filter.as_ref()
            )
        );
        if let Some(rec) = recording {
            pictures.extend(write_pictures(
                &rec,
                &args.out,
                &format!("{task}-{agents}"),
                args.picture_size,
            )?);
        }
        summary.push(serde_json::json!({ "task": task, "agents": agents, "policy": "local", "safety": true, "stats": report.stats, "filter": report.filter }));
    }
    let path = args.out.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)?)?;
    pictures.push(path);
    for p in pictures {
        println!("wrote {}", p.display());
    }
    Ok(())
}
