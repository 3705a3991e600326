//! `hcswarm train`, `hcswarm export`, `hcswarm eval` and `hcswarm plot`.

use super::sim::write_pictures;
use anyhow::{Context, Result, bail};
use burn::tensor::Device;
use clap::Args;
use hcswarm_core::Task;
use hcswarm_experiment::{bundle_policy, plot_runs};
use hcswarm_sim::{EvalReport, evaluate, evaluate_recorded};
use hcswarm_sim::{TaskConfig, TeamPolicy};
use hcswarm_train::checkpoint::{CHECKPOINT_FILE, Checkpoint};
use hcswarm_train::eval::CheckpointPolicy;
use hcswarm_train::export::{BundleId, export_bundle};
use hcswarm_train::{Algorithm, TrainConfig, UpdateMetrics};
use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct TrainArgs {
    /// TOML file of hyper-parameters (`hcswarm train --print-config` prints every key and its default);
    /// the flags below override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Algorithm: mappo, happo (one actor per agent index) or hcmarl (MAPPO with the
    /// hierarchical consensus; its keys are under `[consensus]` in --config) [default: mappo].
    #[arg(long)]
    pub algo: Option<Algorithm>,
    /// Task: predator-prey, rendezvous or navigation [default: rendezvous].
    #[arg(long)]
    pub task: Option<Task>,
    /// Robots per team [default: 3].
    #[arg(long)]
    pub agents: Option<usize>,
    /// Seed of networks, noise and environments [default: 1].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Environment steps in total [default: 2000000].
    #[arg(long)]
    pub steps: Option<u64>,
    /// Environments stepped together [default: 64].
    #[arg(long)]
    pub envs: Option<usize>,
    /// Run directory: config.toml, metrics.csv, checkpoint.mpk, eval.json, bundle/ and
    /// learning_curve.svg are written there.
    #[arg(long, required_unless_present = "print_config")]
    pub out: Option<PathBuf>,
    /// Pass every action through each robot's safety filter during training, as robots run
    /// on the floor [default: off].
    #[arg(long)]
    pub safety_in_loop: bool,
    /// Continue the run saved in --out (its last checkpoint) instead of refusing to overwrite it;
    /// without --config, the run's recorded config.toml is the base the flags override.
    #[arg(long)]
    pub resume: bool,
    /// Threads computing each minibatch's gradients [default: 2].
    #[arg(long)]
    pub threads: Option<usize>,
    /// Print the full configuration and exit without training.
    #[arg(long)]
    pub print_config: bool,
}

pub fn run_train(args: TrainArgs) -> Result<()> {
    // Resuming without --config starts from the run's own recorded config.
    let recorded = args
        .out
        .as_ref()
        .map(|dir| dir.join("config.toml"))
        .filter(|path| args.resume && path.exists());
    let mut config = match args.config.clone().or(recorded) {
        Some(path) => TrainConfig::from_toml_file(&path)?,
        None => TrainConfig::default(),
    };
    if let Some(v) = args.algo {
        config.algo = v;
    }
    if let Some(v) = args.task {
        config.task = v;
    }
    if let Some(v) = args.agents {
        config.agents = v;
    }
    if let Some(v) = args.seed {
        config.seed = v;
    }
    if let Some(v) = args.steps {
        config.steps = v;
    }
    if let Some(v) = args.envs {
        config.envs = v;
    }
    if let Some(v) = args.threads {
        config.threads = v;
    }
    if args.safety_in_loop {
        config.safety_in_loop = true;
    }
    config.validate()?;
    if args.print_config {
        print!("{}", config.to_toml());
        return Ok(());
    }
    let mut on_update = progress_reporter(config.updates() as u64, None);
    let out = args.out.context("--out is required")?;
    let summary =
        hcswarm_train::run::train(config, &out, args.resume, train_device(), &mut on_update)?;
    let s = &summary.evaluation.stats;
    println!(
        "trained {} updates ({} env-steps) in {:.0} s; evaluation over {} episodes: steps {:.1} ± {:.1}, success {:.0} %, collisions {:.2}",
        summary.updates,
        summary.env_steps,
        summary.wall_s,
        s.episodes,
        s.steps_mean,
        s.steps_std_error,
        s.success_rate * 100.0,
        s.collisions_mean
    );
    println!("bundle: {}", summary.bundle_dir.display());
    Ok(())
}

/// Training progress from each update's figures: a progress bar on a terminal, else a log line
/// every 10 s and at the last update; `run` names the run in the log lines.
pub(super) fn progress_reporter(
    updates: u64,
    run: Option<String>,
) -> impl FnMut(&UpdateMetrics, &TrainConfig) {
    let bar = std::io::stderr().is_terminal().then(|| {
        let bar = ProgressBar::new(updates);
        bar.set_style(
            ProgressStyle::with_template(
                "{elapsed_precise} [{bar:30}] {pos}/{len} updates, eta {eta} | {msg}",
            )
            .expect("a valid template")
            .progress_chars("=> "),
        );
        bar
    });
    let mut last_log = std::time::Instant::now();
    move |m: &UpdateMetrics, _: &TrainConfig| {
        let mut msg = format!(
            "{:.0} agent-steps/s, return {:.2}, success {:.0} %, length {:.0}",
            m.agent_steps_per_s,
            m.episode_return,
            m.success_rate * 100.0,
            m.episode_steps
        );
        if m.prey_speed.is_finite() {
            msg.push_str(&format!(", prey speed {:.2}", m.prey_speed));
        }
        if m.agreement.is_finite() {
            // HC-MARL: is the consensus shared, and does it carry anything?
            msg.push_str(&format!(
                ", agreement {:.2} (chance {:.2}), classes {:.1}",
                m.agreement, m.agreement_chance, m.classes_used
            ));
        }
        let last = m.update as u64 >= updates;
        match &bar {
            Some(bar) => {
                bar.set_position(m.update as u64);
                bar.set_message(msg);
                if last {
                    bar.finish();
                }
            }
            None if last_log.elapsed().as_secs() >= 10 || last => {
                last_log = std::time::Instant::now();
                match &run {
                    Some(run) => {
                        tracing::info!(
                            run,
                            update = m.update,
                            updates,
                            env_steps = m.env_steps,
                            "{msg}"
                        )
                    }
                    None => {
                        tracing::info!(update = m.update, updates, env_steps = m.env_steps, "{msg}")
                    }
                }
            }
            None => {}
        }
    }
}

/// The training device: burn's CPU backend with autodiff, unless `BURN_DEVICE` picks another
/// compiled-in backend.
pub(super) fn train_device() -> Device {
    if std::env::var_os("BURN_DEVICE").is_some() {
        Device::default().autodiff()
    } else {
        Device::flex().autodiff()
    }
}

#[derive(Args, Debug)]
pub struct ExportArgs {
    /// Checkpoint file, or a run directory holding checkpoint.mpk.
    pub checkpoint: PathBuf,
    /// Directory to write the bundle into (manifest.json and actor.onnx).
    #[arg(long)]
    pub out: PathBuf,
    /// Bundle name [default: ALGO-TASK-N].
    #[arg(long)]
    pub name: Option<String>,
    /// Bundle version [default: 1].
    #[arg(long)]
    pub bundle_version: Option<String>,
    /// Evaluation episodes to record in the manifest (0: none).
    #[arg(long, default_value_t = 0)]
    pub episodes: usize,
}

pub fn run_export(args: ExportArgs) -> Result<()> {
    let ckpt = Checkpoint::load(&args.checkpoint)?;
    let mut id = BundleId::default_for(&ckpt);
    if let Some(name) = args.name {
        id.name = name;
    }
    if let Some(version) = args.bundle_version {
        id.version = version;
    }
    let mut evaluation = Vec::new();
    if args.episodes > 0 {
        let mut policy = CheckpointPolicy::new(&ckpt);
        let name = args.checkpoint.display().to_string();
        for safety in [false, true] {
            evaluation.push(evaluate(
                &mut policy,
                &name,
                hcswarm_train::task_config(&ckpt.config),
                args.episodes,
                ckpt.config.seed + 1_000_003,
                safety,
            )?);
        }
    }
    let manifest = export_bundle(&ckpt, &args.out, &id, &evaluation)?;
    println!(
        "wrote bundle {}/{} ({} on {}) to {}",
        manifest.name,
        manifest.version,
        manifest.algorithm,
        manifest.task,
        args.out.display()
    );
    Ok(())
}

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// A bundle directory (manifest.json), a checkpoint file, or a run directory.
    pub policy: PathBuf,
    /// Task [default: the one it was trained on].
    #[arg(long)]
    pub task: Option<Task>,
    /// Robots [default: as trained; 3 for a bundle that does not record it].
    #[arg(long)]
    pub agents: Option<usize>,
    /// Episodes to run.
    #[arg(long, default_value_t = 20)]
    pub episodes: usize,
    /// Seed of the evaluation environment.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Also run the same episodes through each robot's safety filter, as robots run on the
    /// floor, and report both.
    #[arg(long)]
    pub safety: bool,
    /// Write the first episode as GIF, SVG trajectory and PNG last frame into this folder
    /// (the filtered run's with `--safety`).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Side of the rendered pictures in pixels.
    #[arg(long, default_value_t = 360)]
    pub picture_size: u32,
    /// Print the report as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

pub fn run_eval(args: EvalArgs) -> Result<()> {
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let name = args.policy.display().to_string();
    let (mut policy, config): (Box<dyn TeamPolicy>, TaskConfig) =
        if args.policy.join("manifest.json").exists() {
            let (policy, config) = bundle_policy(&args.policy, args.agents)?;
            if let Some(task) = args.task.filter(|&t| t != config.task) {
                bail!("bundle {name} was trained on {}, not {task}", config.task);
            }
            (Box::new(policy), config)
        } else {
            let path = if args.policy.is_dir() {
                args.policy.join(CHECKPOINT_FILE)
            } else {
                args.policy.clone()
            };
            let ckpt = Checkpoint::load(&path)?;
            let task = args.task.unwrap_or(ckpt.config.task);
            if task != ckpt.config.task {
                bail!(
                    "checkpoint {name} was trained on {}, not {task}",
                    ckpt.config.task
                );
            }
            let mut config = hcswarm_train::task_config(&ckpt.config);
            config.n_agents = args.agents.unwrap_or(ckpt.config.agents);
            (Box::new(CheckpointPolicy::new(&ckpt)), config)
        };
    let ways: &[bool] = if args.safety {
        &[false, true]
    } else {
        &[false]
    };
    let mut reports = Vec::new();
    let mut pictures = Vec::new();
    for &safety in ways {
        let record = args.record.is_some() && safety == args.safety;
        let (report, recording) = evaluate_recorded(
            policy.as_mut(),
            &name,
            config.clone(),
            args.episodes,
            args.seed,
            safety,
            record,
        )?;
        reports.push(report);
        if let (Some(dir), Some(recording)) = (&args.record, recording) {
            let stem = format!("{}-{}", config.task, config.n_agents);
            pictures = write_pictures(&recording, dir, &stem, args.picture_size)?;
        }
    }
    print_reports(&reports, args.json);
    for path in pictures {
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

fn print_reports(reports: &[EvalReport], json: bool) {
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(reports).expect("reports serialise")
        );
        return;
    }
    println!("{}", super::sim::TABLE_HEADER);
    for r in reports {
        let policy = if r.safety {
            format!("{} + safety", r.policy)
        } else {
            r.policy.clone()
        };
        println!(
            "{}",
            super::sim::table_row(r.task, r.agents, &policy, &r.stats, r.filter.as_ref())
        );
    }
}

#[derive(Args, Debug)]
pub struct PlotArgs {
    /// Run directories; runs with the same algorithm, task and team size are one group
    /// (their seeds give the spread).
    #[arg(required = true)]
    pub runs: Vec<PathBuf>,
    /// Column of metrics.csv to plot against environment steps.
    #[arg(long, default_value = "episode_return")]
    pub metric: String,
    /// SVG file to write.
    #[arg(long, default_value = "learning_curves.svg")]
    pub out: PathBuf,
}

pub fn run_plot(args: PlotArgs) -> Result<()> {
    let groups = plot_runs(&args.runs, &args.metric, &args.out)?;
    println!("wrote {} ({groups} groups)", args.out.display());
    Ok(())
}
