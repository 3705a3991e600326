//! `hcswarm experiment`: the comparison of docs/training.md ("Results"). Trains the runs that
//! are missing, evaluates and archives the finished ones, redraws the curves and rebuilds the
//! results table from the archive.
//!
//! Layout: training runs (checkpoints, bundles) live in `RUNS/SETTING/RUN`; what the table and
//! the curves need is archived in `ARCHIVE/SETTING/RUN` (`summary.json`, `config.toml`,
//! `metrics.csv` thinned to at most [`CURVE_ROWS`] updates) and committed, so a run counts as
//! done once archived, whichever machine ran it. `SETTING` is `TASK-N`, `RUN` is `ALGO-sSEED`.

use super::train::{bundle_policy, plot_runs, progress_reporter, train_device};
use anyhow::{Context, Result, bail};
use clap::Args;
use hcswarm_core::Task;
use hcswarm_train::eval::{EvalReport, evaluate};
use hcswarm_train::{Algorithm, TrainConfig};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// Most rows of an archived `metrics.csv` (the last update is always kept).
pub const CURVE_ROWS: usize = 250;
/// Episodes of the evaluation every archived run gets, without and through the filter.
pub const EVAL_EPISODES: usize = 50;
/// Seed of that evaluation: the same starts for every run.
pub const EVAL_SEED: u64 = 1;

#[derive(Args, Debug)]
pub struct ExperimentArgs {
    /// The whole protocol in one file (experiments/paper.toml): arms (an algorithm and its
    /// config changes, e.g. HC-MARL's controls), and stages of settings x arms x seeds run
    /// in order. Without it the flags below make one stage of plain algorithms.
    #[arg(long, conflicts_with_all = ["settings", "seeds", "algos"])]
    pub spec: Option<PathBuf>,
    /// Settings as TASK:ROBOTS:ENV_STEPS; every algorithm and seed gets the same budget.
    #[arg(default_values = [
        "rendezvous:3:2000000",
        "rendezvous:5:6000000",
        "navigation:3:20000000",
        "predator-prey:3:20000000",
    ])]
    pub settings: Vec<Setting>,
    /// Training runs' directory (checkpoints, bundles, metrics).
    #[arg(long, default_value = "runs/compare")]
    pub runs: PathBuf,
    /// Archive of finished runs; results.md, results.json and the curves go in its parent.
    #[arg(long, default_value = "docs/results/runs")]
    pub archive: PathBuf,
    /// Seeds, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1,2,3")]
    pub seeds: Vec<u64>,
    /// Algorithms, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "mappo,happo,hcmarl")]
    pub algos: Vec<Algorithm>,
    /// Per-task settings: TASK.toml there is the base config of every run on that task
    /// (the command line sets algorithm, robots, seed and steps).
    #[arg(long, default_value = "train/configs")]
    pub configs: PathBuf,
    /// Train nothing: only evaluate and archive finished runs, redraw and tabulate.
    #[arg(long)]
    pub no_train: bool,
    /// Change nothing: say what each run would do (archived, to archive, to resume, to train)
    /// and how many env-steps are left.
    #[arg(long, conflicts_with = "no_train")]
    pub dry_run: bool,
}

/// One setting of the comparison: a task, a team size and an env-step budget.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Setting {
    pub task: Task,
    pub agents: usize,
    pub steps: u64,
}

impl FromStr for Setting {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let parts: Vec<&str> = s.split(':').collect();
        let [task, agents, steps] = parts[..] else {
            return Err(format!(
                "setting {s:?} is not TASK:ROBOTS:ENV_STEPS (e.g. rendezvous:3:2000000)"
            ));
        };
        let task = task.parse::<Task>().map_err(|e| e.to_string())?;
        let agents = agents
            .parse()
            .ok()
            .filter(|&n| n >= 1)
            .ok_or_else(|| format!("setting {s:?}: robots must be a whole number >= 1"))?;
        let steps = steps
            .parse()
            .ok()
            .filter(|&n| n >= 1)
            .ok_or_else(|| format!("setting {s:?}: env-steps must be a whole number >= 1"))?;
        Ok(Setting {
            task,
            agents,
            steps,
        })
    }
}

impl fmt::Display for Setting {
    /// The setting's directory name, `TASK-N`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}-{}", self.task, self.agents)
    }
}

/// What the table needs of one finished run (`ARCHIVE/SETTING/RUN/summary.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    pub wall_s: f64,
    pub env_steps: u64,
    /// Mean steps to complete over the evaluation episodes, without the filter.
    pub steps: f64,
    pub success: f64,
    /// The same episodes through each robot's safety filter.
    pub steps_safe: f64,
    pub success_safe: f64,
}

/// An experiment's protocol (`--spec FILE`, TOML): where runs and results go, the arms,
/// and the stages in the order they run.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Spec {
    /// Training runs' directory (relative paths are from where `hcswarm experiment` runs).
    pub runs: PathBuf,
    /// Archive of finished runs; results.md, results.json and the curves go in its parent.
    pub archive: PathBuf,
    /// Per-task base configs (TASK.toml).
    #[serde(default = "default_configs")]
    pub configs: PathBuf,
    /// Arms by name (the name is the run's directory prefix: `ARM-sSEED`).
    pub arms: BTreeMap<String, Arm>,
    /// Stages, run in this order; a run named by two stages trains once.
    pub stage: Vec<Stage>,
    /// Further archives whose runs' measured wall time estimates the time left (after the
    /// spec's own archive).
    #[serde(default)]
    pub estimate_from: Vec<PathBuf>,
}

fn default_configs() -> PathBuf {
    PathBuf::from("train/configs")
}

/// One arm: an algorithm and changes to the task's base config (any `TrainConfig` keys,
/// e.g. `set = { consensus = { classes = 1 } }`), the same in every setting.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Arm {
    pub algo: Algorithm,
    #[serde(default)]
    pub set: toml::Table,
}

/// One stage: every arm on every setting with every seed.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stage {
    pub name: String,
    /// `TASK:ROBOTS:ENV_STEPS`.
    pub settings: Vec<String>,
    pub arms: Vec<String>,
    pub seeds: Vec<u64>,
}

/// One run of the protocol.
#[derive(Clone, Debug, PartialEq)]
pub struct PlannedRun {
    pub stage: String,
    pub setting: Setting,
    pub arm: String,
    pub algo: Algorithm,
    pub seed: u64,
    /// `SETTING/ARM-sSEED`, its directory under the runs and the archive.
    pub name: String,
}

impl Spec {
    /// Reads and checks a spec file: every stage's settings parse and names known arms, and
    /// every arm's changes give a valid config.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the experiment spec {}", path.display()))?;
        let spec: Spec =
            toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
        for (name, arm) in &spec.arms {
            hcswarm_core::check_chunk("arm name", name)?;
            // Any setting will do: the changes must give a valid config on their own.
            let probe = Setting {
                task: Task::Rendezvous,
                agents: 3,
                steps: 1 << 30,
            };
            spec.config(&probe, arm, 1)
                .with_context(|| format!("{}: arm {name}", path.display()))?;
        }
        for stage in &spec.stage {
            for arm in &stage.arms {
                anyhow::ensure!(
                    spec.arms.contains_key(arm),
                    "{}: stage {} names arm {arm:?}, which [arms] does not define",
                    path.display(),
                    stage.name
                );
            }
            for setting in &stage.settings {
                setting.parse::<Setting>().map_err(|e| {
                    anyhow::anyhow!("{}: stage {}: {e}", path.display(), stage.name)
                })?;
            }
        }
        Ok(spec)
    }

    /// The one-stage protocol of the command-line flags.
    fn of_flags(args: &ExperimentArgs) -> Self {
        Spec {
            runs: args.runs.clone(),
            archive: args.archive.clone(),
            configs: args.configs.clone(),
            arms: args
                .algos
                .iter()
                .map(|&algo| {
                    (
                        algo.name().to_owned(),
                        Arm {
                            algo,
                            set: toml::Table::new(),
                        },
                    )
                })
                .collect(),
            stage: vec![Stage {
                name: "comparison".into(),
                settings: args
                    .settings
                    .iter()
                    .map(|s| format!("{}:{}:{}", s.task, s.agents, s.steps))
                    .collect(),
                arms: args.algos.iter().map(|a| a.name().to_owned()).collect(),
                seeds: args.seeds.clone(),
            }],
            estimate_from: Vec::new(),
        }
    }

    /// Every run in training order: stage by stage, per setting seed by seed, every arm of
    /// a seed before the next seed (the first seeds of every arm finish first).
    pub fn runs(&self) -> Vec<PlannedRun> {
        let mut seen = std::collections::BTreeSet::new();
        let mut runs = Vec::new();
        for stage in &self.stage {
            for setting in &stage.settings {
                let Ok(setting) = setting.parse::<Setting>() else {
                    continue;
                };
                for &seed in &stage.seeds {
                    for arm in &stage.arms {
                        let Some(a) = self.arms.get(arm) else {
                            continue;
                        };
                        let name = format!("{setting}/{arm}-s{seed}");
                        if seen.insert(name.clone()) {
                            runs.push(PlannedRun {
                                stage: stage.name.clone(),
                                setting,
                                arm: arm.clone(),
                                algo: a.algo,
                                seed,
                                name,
                            });
                        }
                    }
                }
            }
        }
        runs
    }

    /// The config of `arm` on `setting` with `seed`: the task's base config, the arm's
    /// changes, then algorithm, task, robots, seed and budget.
    pub fn config(&self, setting: &Setting, arm: &Arm, seed: u64) -> Result<TrainConfig> {
        let task_file = self.configs.join(format!("{}.toml", setting.task));
        let mut table = if task_file.exists() {
            let text = std::fs::read_to_string(&task_file)
                .with_context(|| format!("reading {}", task_file.display()))?;
            toml::from_str::<toml::Table>(&text)
                .with_context(|| format!("parsing {}", task_file.display()))?
        } else {
            toml::Table::new()
        };
        merge(&mut table, &arm.set);
        let mut config = TrainConfig::from_toml_str(&toml::to_string(&table)?)?;
        config.algo = arm.algo;
        config.task = setting.task;
        config.agents = setting.agents;
        config.seed = seed;
        config.steps = setting.steps;
        config.validate()?;
        Ok(config)
    }
}

/// `changes` into `base`, tables key by key (a nested table changes only the keys it names).
fn merge(base: &mut toml::Table, changes: &toml::Table) {
    for (key, value) in changes {
        match (base.get_mut(key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(c)) => merge(b, c),
            _ => {
                base.insert(key.clone(), value.clone());
            }
        }
    }
}

pub fn run(args: ExperimentArgs) -> Result<()> {
    let spec = match &args.spec {
        Some(path) => Spec::read(path)?,
        None => Spec::of_flags(&args),
    };
    if args.dry_run {
        println!("{}", plan(&spec));
        return Ok(());
    }
    let mut failed = Vec::new();
    let mut archived = 0;
    if !args.no_train {
        // What finished before (an earlier call stopped between training and archiving) is
        // archived before anything trains.
        archived += refresh(&spec)?.0;
        if !spec.configs.is_dir() {
            tracing::warn!(
                "no per-task settings at {}: every run trains with the default config",
                spec.configs.display()
            );
        }
        for planned in spec.runs() {
            match train_run(&spec, &planned) {
                // Archived and tabulated at once, so a finished run survives whatever stops
                // the ones after it.
                Ok(true) => archived += refresh(&spec)?.0,
                Ok(false) => {}
                Err(e) => {
                    eprintln!("{}: failed: {e:#}", planned.name);
                    failed.push(planned.name);
                }
            }
        }
    }
    let (now, table) = refresh(&spec)?;
    println!(
        "archived {} run(s); {}:\n{table}",
        archived + now,
        results_dir(&spec.archive).join("results.md").display()
    );
    if !failed.is_empty() {
        bail!("{} run(s) failed: {}", failed.len(), failed.join(", "));
    }
    Ok(())
}

/// Archives the finished runs not archived yet, redraws the curves and rewrites the table;
/// returns how many runs it archived, and the table.
fn refresh(spec: &Spec) -> Result<(usize, String)> {
    let archived = archive_finished(&spec.runs, &spec.archive)?;
    let out = results_dir(&spec.archive);
    redraw_curves(&spec.archive, &out)?;
    Ok((archived, write_results(&spec.archive, &out)?))
}

/// Trains one run unless it is finished (archived, or with an `eval.json`); resumes it from
/// its checkpoint when it was interrupted. Returns whether it trained.
fn train_run(spec: &Spec, planned: &PlannedRun) -> Result<bool> {
    let run = planned.name.as_str();
    let dir = spec.runs.join(run);
    let busy = || {
        println!("== {run}: another process is training it; skipped");
        Ok(false)
    };
    let state = run_state(spec, run);
    match state {
        RunState::Archived | RunState::Finished => return Ok(false),
        RunState::Busy => return busy(),
        RunState::Interrupted { .. } | RunState::Missing => {}
    }
    let task_file = spec.configs.join(format!("{}.toml", planned.setting.task));
    let config = spec.config(&planned.setting, &spec.arms[&planned.arm], planned.seed)?;
    let resume = matches!(state, RunState::Interrupted { .. });
    println!(
        "== {run}: {} {}",
        if resume { "resuming" } else { "training" },
        if task_file.exists() {
            format!("with {}", task_file.display())
        } else {
            "with the default config".to_owned()
        }
    );
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut on_update = progress_reporter(config.updates() as u64, Some(run.to_owned()));
    let summary =
        match hcswarm_train::run::train(config, &dir, resume, train_device(), &mut on_update) {
            Ok(summary) => summary,
            // Taken by another process since the check above.
            Err(hcswarm_train::TrainError::Busy { .. }) => return busy(),
            Err(e) => return Err(e.into()),
        };
    let s = &summary.evaluation.stats;
    println!(
        "   {run}: {} env-steps in {:.0} s; {} episodes: steps {:.1}, success {:.0} %",
        summary.env_steps,
        summary.wall_s,
        s.episodes,
        s.steps_mean,
        s.success_rate * 100.0
    );
    Ok(true)
}

/// Where one run of the comparison stands.
#[derive(Clone, Copy, Debug)]
enum RunState {
    /// Its summary is in the archive: it counts in the table.
    Archived,
    /// Trained and evaluated (`eval.json`), waiting to be archived.
    Finished,
    /// Stopped with a checkpoint; `env_steps` done at its last recorded update (0 when
    /// `metrics.csv` does not say).
    Interrupted { env_steps: u64 },
    /// Not started.
    Missing,
    /// Another process is training it now (it holds the run's lock).
    Busy,
}

fn run_state(spec: &Spec, run: &str) -> RunState {
    let dir = spec.runs.join(run);
    if spec.archive.join(run).join("summary.json").exists() {
        RunState::Archived
    } else if hcswarm_train::run::is_training(&dir) {
        RunState::Busy
    } else if dir.join("eval.json").exists() {
        RunState::Finished
    } else if dir
        .join(hcswarm_train::checkpoint::CHECKPOINT_FILE)
        .exists()
    {
        let env_steps = std::fs::read_to_string(dir.join("metrics.csv"))
            .ok()
            .and_then(|m| last_value(&m, "env_steps").ok())
            .map_or(0, |v| v as u64);
        RunState::Interrupted { env_steps }
    } else {
        RunState::Missing
    }
}

/// Seconds per env-step of `planned`, measured on archived runs: the same setting and arm,
/// else the same arm on any setting, else any run of the same algorithm, scaled by the
/// team size (a step of N robots costs about N robot-steps). `None` with nothing measured.
fn seconds_per_env_step(archives: &[&Path], planned: &PlannedRun) -> Option<f64> {
    let mut same_setting = Vec::new();
    let mut same_arm = Vec::new();
    let mut same_algo = Vec::new();
    let settings = archives.iter().flat_map(|a| subdirs(a).unwrap_or_default());
    for setting in settings {
        let setting_name = dir_name(&setting);
        let Some(agents) = setting_name
            .rsplit_once('-')
            .and_then(|(_, n)| n.parse::<f64>().ok())
        else {
            continue;
        };
        for run in subdirs(&setting).unwrap_or_default() {
            let Ok(text) = std::fs::read_to_string(run.join("summary.json")) else {
                continue;
            };
            let Ok(r) = serde_json::from_str::<RunResult>(&text) else {
                continue;
            };
            if r.env_steps == 0 {
                continue;
            }
            let per_robot_step = r.wall_s / r.env_steps as f64 / agents;
            let run_name = dir_name(&run);
            let arm = run_name
                .rsplit_once("-s")
                .map_or(run_name.as_str(), |(a, _)| a);
            let algo = std::fs::read_to_string(run.join("config.toml"))
                .ok()
                .and_then(|t| TrainConfig::from_toml_str(&t).ok())
                .map(|c| c.algo);
            if setting_name == planned.setting.to_string() && arm == planned.arm {
                same_setting.push(per_robot_step);
            } else if arm == planned.arm {
                same_arm.push(per_robot_step);
            } else if algo == Some(planned.algo) {
                same_algo.push(per_robot_step);
            }
        }
    }
    let pick = [same_setting, same_arm, same_algo]
        .into_iter()
        .find(|v| !v.is_empty())?;
    Some(mean(&pick) * planned.setting.agents as f64)
}

fn hours(seconds: f64) -> String {
    if seconds < 3600.0 {
        format!("{:.0} min", seconds / 60.0)
    } else {
        format!("{:.1} h", seconds / 3600.0)
    }
}

/// What a call would do, one line per run with the time left estimated from measured
/// throughput, a total per stage, and the env-steps left; changes nothing.
fn plan(spec: &Spec) -> String {
    let mut lines = Vec::new();
    let (mut to_train, mut left) = (0, 0u64);
    let (mut total_s, mut unknown) = (0.0, 0usize);
    let mut stage_s: Vec<(String, f64, usize)> = Vec::new();
    let mut archives = vec![spec.archive.as_path()];
    archives.extend(spec.estimate_from.iter().map(PathBuf::as_path));
    for planned in spec.runs() {
        let (setting, run) = (planned.setting, planned.name.as_str());
        if stage_s.last().is_none_or(|(s, _, _)| *s != planned.stage) {
            stage_s.push((planned.stage.clone(), 0.0, 0));
            lines.push(format!("-- stage {}", planned.stage));
        }
        let mut estimate = |steps: u64| match seconds_per_env_step(&archives, &planned) {
            Some(per_step) => {
                let s = per_step * steps as f64;
                total_s += s;
                if let Some((_, t, _)) = stage_s.last_mut() {
                    *t += s;
                }
                format!(", about {}", hours(s))
            }
            None => {
                unknown += 1;
                if let Some((_, _, u)) = stage_s.last_mut() {
                    *u += 1;
                }
                String::new()
            }
        };
        let what = match run_state(spec, run) {
            RunState::Archived => "archived".to_owned(),
            RunState::Finished => "finished: evaluate and archive".to_owned(),
            RunState::Busy => "another process is training it".to_owned(),
            RunState::Interrupted { env_steps } => {
                let done = env_steps.min(setting.steps);
                to_train += 1;
                left += setting.steps - done;
                format!(
                    "resume from its checkpoint ({done} of {} env-steps done){}",
                    setting.steps,
                    estimate(setting.steps - done)
                )
            }
            RunState::Missing => {
                to_train += 1;
                left += setting.steps;
                format!(
                    "train {} env-steps{}",
                    setting.steps,
                    estimate(setting.steps)
                )
            }
        };
        lines.push(format!("{run:<28} {what}"));
    }
    for (stage, s, u) in &stage_s {
        lines.push(format!(
            "stage {stage}: about {} of training left{}",
            hours(*s),
            if *u > 0 {
                format!(" and {u} run(s) not estimated")
            } else {
                String::new()
            }
        ));
    }
    lines.push(format!(
        "{to_train} run(s) to train or resume: {left} env-steps left, about {} at the archive's measured throughput{}",
        hours(total_s),
        if unknown > 0 {
            format!(" ({unknown} run(s) with nothing measured to estimate from)")
        } else {
            String::new()
        }
    ));
    lines.join("\n")
}

/// Where results.md, results.json and the curves go: the archive's parent.
fn results_dir(archive: &Path) -> PathBuf {
    match archive.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_owned(),
        _ => PathBuf::from("."),
    }
}

/// The last component of a directory from [`subdirs`].
fn dir_name(dir: &Path) -> String {
    dir.file_name()
        .expect("a directory entry has a name")
        .to_string_lossy()
        .into_owned()
}

/// Sorted subdirectories of `dir` (none when it does not exist).
fn subdirs(dir: &Path) -> Result<Vec<PathBuf>> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(Vec::new());
    };
    let mut dirs = Vec::new();
    for entry in entries {
        let path = entry?.path();
        if path.is_dir() {
            dirs.push(path);
        }
    }
    dirs.sort();
    Ok(dirs)
}

/// Evaluates every finished run in `runs` that is not archived yet (its bundle on
/// [`EVAL_EPISODES`] seeded episodes, both ways; kept as `eval50.json`) and archives it.
/// Returns how many it archived.
fn archive_finished(runs: &Path, archive: &Path) -> Result<usize> {
    let mut archived = 0;
    for setting in subdirs(runs)? {
        for dir in subdirs(&setting)? {
            // A run another process is still finishing (its bundle follows eval.json) waits.
            if !dir.join("eval.json").exists() || hcswarm_train::run::is_training(&dir) {
                continue;
            }
            let dst = archive.join(dir_name(&setting)).join(dir_name(&dir));
            if dst.join("summary.json").exists() {
                continue;
            }
            let reports = evaluation(&dir)?;
            let metrics = std::fs::read_to_string(dir.join("metrics.csv"))
                .with_context(|| format!("reading {}/metrics.csv", dir.display()))?;
            let result = run_result(&metrics, &reports)
                .with_context(|| format!("summarising {}", dir.display()))?;
            std::fs::create_dir_all(&dst)?;
            std::fs::copy(dir.join("config.toml"), dst.join("config.toml"))?;
            std::fs::write(dst.join("metrics.csv"), thin_metrics(&metrics, CURVE_ROWS))?;
            std::fs::write(
                dst.join("summary.json"),
                serde_json::to_string_pretty(&result)? + "\n",
            )?;
            println!("archived {}", dst.display());
            archived += 1;
        }
    }
    Ok(archived)
}

/// The run's evaluation of record: `eval50.json` if it was made, else made now from its bundle.
fn evaluation(dir: &Path) -> Result<Vec<EvalReport>> {
    let path = dir.join("eval50.json");
    if path.exists() {
        let text = std::fs::read_to_string(&path)?;
        return serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()));
    }
    let bundle = dir.join("bundle");
    let (mut policy, config) = bundle_policy(&bundle, None)?;
    let mut reports = Vec::new();
    for safety in [false, true] {
        reports.push(evaluate(
            &mut policy,
            &bundle.display().to_string(),
            config.clone(),
            EVAL_EPISODES,
            EVAL_SEED,
            safety,
        )?);
    }
    std::fs::write(&path, serde_json::to_string_pretty(&reports)?)?;
    Ok(reports)
}

/// A run's row of figures from its `metrics.csv` (wall time and env-steps of the last update)
/// and its evaluation (without and through the filter).
pub fn run_result(metrics: &str, reports: &[EvalReport]) -> Result<RunResult> {
    let report = |safety: bool| {
        reports
            .iter()
            .find(|r| r.safety == safety)
            .with_context(|| format!("no evaluation with safety {safety}"))
    };
    let (plain, safe) = (report(false)?, report(true)?);
    Ok(RunResult {
        wall_s: last_value(metrics, "wall_s")?,
        env_steps: last_value(metrics, "env_steps")? as u64,
        steps: plain.stats.steps_mean,
        success: plain.stats.success_rate,
        steps_safe: safe.stats.steps_mean,
        success_safe: safe.stats.success_rate,
    })
}

/// Column `name` of the last update in `metrics.csv`.
fn last_value(metrics: &str, name: &str) -> Result<f64> {
    let mut lines = metrics.lines().filter(|l| !l.is_empty());
    let header = lines.next().context("metrics.csv is empty")?;
    let last = lines.next_back().context("metrics.csv has no update")?;
    let i = header
        .split(',')
        .position(|h| h == name)
        .with_context(|| format!("metrics.csv has no {name} column"))?;
    last.split(',')
        .nth(i)
        .and_then(|v| v.parse::<f64>().ok())
        .with_context(|| format!("metrics.csv: bad {name} in the last row"))
}

/// `metrics.csv` with at most about `rows` updates: every k-th row from the first, and the last.
pub fn thin_metrics(metrics: &str, rows: usize) -> String {
    let mut lines = metrics.lines().filter(|l| !l.is_empty());
    let Some(header) = lines.next() else {
        return String::new();
    };
    let data: Vec<&str> = lines.collect();
    let step = data.len().div_ceil(rows.max(1)).max(1);
    let mut kept: Vec<&str> = data.iter().copied().step_by(step).collect();
    if data.len() > 1 && !(data.len() - 1).is_multiple_of(step) {
        kept.push(data[data.len() - 1]);
    }
    let mut out = String::from(header);
    out.push('\n');
    for line in kept {
        out.push_str(line);
        out.push('\n');
    }
    out
}

/// Each archived setting's learning curves (episode return, mean and spread over seeds per
/// algorithm) and HC-MARL's agreement curves, from every archived run that has metrics.
fn redraw_curves(archive: &Path, out: &Path) -> Result<()> {
    for setting in subdirs(archive)? {
        let runs: Vec<PathBuf> = subdirs(&setting)?
            .into_iter()
            .filter(|d| d.join("metrics.csv").exists())
            .collect();
        if runs.is_empty() {
            continue;
        }
        let name = dir_name(&setting);
        plot_runs(
            &runs,
            "episode_return",
            &out.join(format!("{name}-learning_curves.svg")),
        )?;
        let hcmarl: Vec<PathBuf> = runs
            .iter()
            .filter(|d| dir_name(d).starts_with("hcmarl-"))
            .cloned()
            .collect();
        if !hcmarl.is_empty() {
            plot_runs(
                &hcmarl,
                "agreement",
                &out.join(format!("{name}-agreement_curves.svg")),
            )?;
        }
    }
    Ok(())
}

/// Every archived run's figures, grouped by setting and algorithm, in the order of
/// results.json.
#[derive(Debug, Default, PartialEq, Serialize)]
pub struct Group {
    pub steps: Vec<f64>,
    pub steps_safe: Vec<f64>,
    pub success: Vec<f64>,
    pub success_safe: Vec<f64>,
    pub wall: Vec<f64>,
    pub env_steps: Vec<u64>,
}

/// The archive's runs grouped by `SETTING/ALGO`, and the runs whose metrics were lost (they
/// count in the table, but not in the curves).
pub fn read_archive(archive: &Path) -> Result<(BTreeMap<String, Group>, Vec<String>)> {
    let mut groups: BTreeMap<String, Group> = BTreeMap::new();
    let mut uncurved = Vec::new();
    for setting in subdirs(archive)? {
        let setting_name = dir_name(&setting);
        // A setting's curves are drawn once one of its runs has metrics; only there is a run
        // without them missing.
        let mut curved = false;
        let mut without_metrics = Vec::new();
        for run in subdirs(&setting)? {
            let has_metrics = run.join("metrics.csv").exists();
            curved |= has_metrics;
            let path = run.join("summary.json");
            if !path.exists() {
                continue;
            }
            let text = std::fs::read_to_string(&path)?;
            let r: RunResult = serde_json::from_str(&text)
                .with_context(|| format!("parsing {}", path.display()))?;
            let run_name = dir_name(&run);
            let algo = run_name
                .rsplit_once("-s")
                .map_or(run_name.as_str(), |(a, _)| a);
            let g = groups.entry(format!("{setting_name}/{algo}")).or_default();
            g.steps.push(r.steps);
            g.steps_safe.push(r.steps_safe);
            g.success.push(r.success);
            g.success_safe.push(r.success_safe);
            g.wall.push(r.wall_s);
            g.env_steps.push(r.env_steps);
            if !has_metrics {
                without_metrics.push(format!("{setting_name}/{run_name}"));
            }
        }
        if curved {
            uncurved.extend(without_metrics);
        }
    }
    Ok((groups, uncurved))
}

/// The results table (markdown): per setting and algorithm, mean ± standard error over seeds
/// of each seed's evaluation mean, success, and mean wall time.
pub fn results_table(groups: &BTreeMap<String, Group>, uncurved: &[String]) -> String {
    let mut lines = vec![
        "| setting | algorithm | seeds | env-steps | steps to complete | through the filter | success | success through the filter | wall (min) |".to_owned(),
        "|---|---|---|---|---|---|---|---|---|".to_owned(),
    ];
    for (key, g) in groups {
        let (setting, algo) = key.split_once('/').unwrap_or((key, ""));
        let env_steps = g.env_steps.iter().copied().max().unwrap_or(0);
        lines.push(format!(
            "| {setting} | {algo} | {} | {} | {} | {} | {} | {} | {:.1} |",
            g.steps.len(),
            general_3(env_steps as f64),
            mean_and_error(&g.steps),
            mean_and_error(&g.steps_safe),
            percent(&g.success),
            percent(&g.success_safe),
            mean(&g.wall) / 60.0,
        ));
    }
    if !uncurved.is_empty() {
        lines.push(String::new());
        lines.push(format!(
            "In the table but not in their setting's curves (metrics lost with the machine they ran on): {}.",
            uncurved.join(", ")
        ));
    }
    lines.join("\n") + "\n"
}

/// Writes results.md and results.json in `out` from the archive; returns the table.
fn write_results(archive: &Path, out: &Path) -> Result<String> {
    let (groups, uncurved) = read_archive(archive)?;
    let table = results_table(&groups, &uncurved);
    std::fs::create_dir_all(out)?;
    std::fs::write(out.join("results.md"), &table)?;
    std::fs::write(
        out.join("results.json"),
        serde_json::to_string_pretty(&groups)? + "\n",
    )?;
    Ok(table)
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// `m ± se` over seeds (standard error of the mean), or `m (1 seed)`.
fn mean_and_error(v: &[f64]) -> String {
    let m = mean(v);
    if v.len() == 1 {
        return format!("{m:.1} (1 seed)");
    }
    let n = v.len() as f64;
    let se = (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0) / n).sqrt();
    format!("{m:.1} ± {se:.1}")
}

fn percent(v: &[f64]) -> String {
    format!("{:.0} %", 100.0 * mean(v))
}

/// A number to 3 significant digits, as C's `%.3g` writes it (2e+07, 6e+06, 8.19e+03, 512).
fn general_3(x: f64) -> String {
    if x == 0.0 || !x.is_finite() {
        return format!("{x}");
    }
    let sci = format!("{x:.2e}");
    let (mantissa, exp) = sci.split_once('e').expect("exponent form");
    let exp: i32 = exp.parse().expect("an exponent");
    let trim = |s: String| {
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_owned()
        } else {
            s
        }
    };
    if !(-4..3).contains(&exp) {
        let sign = if exp < 0 { '-' } else { '+' };
        format!("{}e{sign}{:02}", trim(mantissa.to_owned()), exp.abs())
    } else {
        let decimals = (2 - exp).max(0) as usize;
        trim(format!("{x:.decimals$}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_parse_and_name_their_directory() {
        let s: Setting = "predator-prey:3:20000000".parse().unwrap();
        assert_eq!(
            s,
            Setting {
                task: Task::PredatorPrey,
                agents: 3,
                steps: 20_000_000
            }
        );
        assert_eq!(s.to_string(), "predator-prey-3");
        for bad in [
            "rendezvous:3",
            "rendezvous:0:100",
            "rendezvous:3:x",
            "tag:3:100",
        ] {
            assert!(bad.parse::<Setting>().is_err(), "{bad}");
        }
    }

    #[test]
    fn numbers_read_like_percent_g() {
        for (x, text) in [
            (2e7, "2e+07"),
            (6e6, "6e+06"),
            (8192.0, "8.19e+03"),
            (19_996_672.0, "2e+07"),
            (1_500_000.0, "1.5e+06"),
            (512.0, "512"),
            (12.0, "12"),
            (0.5, "0.5"),
            (999.6, "1e+03"),
        ] {
            assert_eq!(general_3(x), text, "{x}");
        }
    }

    fn csv(rows: usize) -> String {
        let mut s = "update,env_steps,wall_s\n".to_owned();
        for u in 1..=rows {
            s.push_str(&format!("{u},{},{}\n", u * 4096, u as f64 * 0.5));
        }
        s
    }

    fn updates(thinned: &str) -> Vec<usize> {
        thinned
            .lines()
            .skip(1)
            .map(|l| l.split(',').next().unwrap().parse().unwrap())
            .collect()
    }

    #[test]
    fn thinning_keeps_every_kth_update_and_the_last() {
        assert_eq!(updates(&thin_metrics(&csv(5), 250)), vec![1, 2, 3, 4, 5]);
        let kept = updates(&thin_metrics(&csv(4882), 250));
        // Every 20th of 4882 updates (245 rows), then the last.
        assert_eq!(kept.len(), 246);
        assert_eq!(&kept[..3], &[1, 21, 41]);
        assert_eq!(*kept.last().unwrap(), 4882);
        // When the stride lands on the last update it is not repeated.
        assert_eq!(updates(&thin_metrics(&csv(7), 3)), vec![1, 4, 7]);
        assert!(thin_metrics(&csv(500), 250).starts_with("update,env_steps,wall_s\n"));
    }

    fn report(safety: bool, steps: f64, success: f64) -> EvalReport {
        let stats = hcswarm_sim::EpisodeStats {
            steps_mean: steps,
            success_rate: success,
            ..Default::default()
        };
        EvalReport {
            policy: "p".into(),
            task: Task::Navigation,
            agents: 3,
            seed: 1,
            safety,
            stats,
            filter: None,
        }
    }

    #[test]
    fn a_run_is_summarised_from_its_last_update_and_both_evaluations() {
        let r = run_result(
            &csv(10),
            &[report(true, 300.0, 0.9), report(false, 200.0, 1.0)],
        )
        .unwrap();
        assert_eq!(
            r,
            RunResult {
                wall_s: 5.0,
                env_steps: 40960,
                steps: 200.0,
                success: 1.0,
                steps_safe: 300.0,
                success_safe: 0.9
            }
        );
        assert!(run_result(&csv(10), &[report(false, 1.0, 1.0)]).is_err());
        assert!(run_result("update,env_steps\n1,2\n", &[]).is_err());
    }

    #[test]
    fn the_table_gives_mean_and_standard_error_over_seeds() {
        let dir = tempfile::tempdir().unwrap();
        let write = |run: &str, steps: f64, success: f64, metrics: bool| {
            let d = dir.path().join(run);
            std::fs::create_dir_all(&d).unwrap();
            let r = RunResult {
                wall_s: 600.0,
                env_steps: 20_000_000,
                steps,
                success,
                steps_safe: steps * 2.0,
                success_safe: success / 2.0,
            };
            std::fs::write(d.join("summary.json"), serde_json::to_string(&r).unwrap()).unwrap();
            if metrics {
                std::fs::write(d.join("metrics.csv"), csv(2)).unwrap();
            }
        };
        write("navigation-3/mappo-s1", 180.0, 1.0, true);
        write("navigation-3/mappo-s2", 190.0, 1.0, true);
        write("navigation-3/mappo-s3", 200.0, 0.5, false);
        write("rendezvous-3/hcmarl-s1", 12.0, 1.0, false);
        let (groups, uncurved) = read_archive(dir.path()).unwrap();
        assert_eq!(
            groups["navigation-3/mappo"].steps,
            vec![180.0, 190.0, 200.0]
        );
        // Rendezvous has no curves at all, so none of its runs is missing from them.
        assert_eq!(uncurved, vec!["navigation-3/mappo-s3".to_owned()]);
        let table = results_table(&groups, &uncurved);
        let rows: Vec<&str> = table.lines().collect();
        // se = sqrt(((-10)^2 + 0 + 10^2) / 2 / 3) = 5.77
        assert_eq!(
            rows[2],
            "| navigation-3 | mappo | 3 | 2e+07 | 190.0 ± 5.8 | 380.0 ± 11.5 | 83 % | 42 % | 10.0 |"
        );
        assert_eq!(
            rows[3],
            "| rendezvous-3 | hcmarl | 1 | 2e+07 | 12.0 (1 seed) | 24.0 (1 seed) | 100 % | 50 % | 10.0 |"
        );
        assert!(rows[5].ends_with("navigation-3/mappo-s3."), "{table}");
    }
}
