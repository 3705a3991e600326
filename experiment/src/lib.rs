//! hcswarm's experiment runner: a protocol of training runs (arms x settings x seeds, in
//! stages) trained, resumed, evaluated and archived, and the results table and curves rebuilt
//! from the archive. `hcswarm experiment` is a thin shell over it.
//!
//! Layout: training runs (checkpoints, bundles) live in `RUNS/SETTING/RUN`; what the table and
//! the curves need is archived in `ARCHIVE/SETTING/RUN` (`summary.json`, `config.toml`,
//! `metrics.csv` thinned to at most [`CURVE_ROWS`] updates, and the bundle of the runs the
//! spec's `bundles` names) and committed, so a run counts as done once archived, whichever
//! machine ran it. `SETTING` is `TASK-N`, `RUN` is `ARM-sSEED`. An interrupted run can be
//! parked in the archive too ([`park`]: `ARCHIVE/SETTING/RUN/parked`, its checkpoint and
//! metrics), so a machine without its run directory resumes it from there.

pub mod archive;
pub mod compare;
pub mod policy;
pub mod spec;

pub use archive::{
    CURVE_ROWS, EVAL_EPISODES, EVAL_SEED, Group, RunResult, read_archive, results_dir,
    results_table, run_result, thin_metrics,
};
pub use compare::{Baselines, ablation_table, bootstrap_difference, significance_table};
pub use policy::{BundleTeam, bundle_policy, plot_runs};
pub use spec::{Arm, PlannedRun, Setting, Spec, Stage};

use anyhow::{Context, Result};
use archive::{
    PARKED, archive_finished, dir_name, last_value, mean, redraw_curves, subdirs, write_results,
};
use burn::tensor::Device;
use hcswarm_train::checkpoint::CHECKPOINT_FILE;
use hcswarm_train::{TrainConfig, UpdateMetrics};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Archives the finished runs not archived yet, redraws the curves and rewrites the table;
/// returns how many runs it archived, and the table.
pub fn refresh(spec: &Spec, out: &mut dyn Write) -> Result<(usize, String)> {
    let archived = archive_finished(&spec.runs, &spec.archive, &spec.bundles, out)?;
    let out = results_dir(&spec.archive);
    redraw_curves(&spec.archive, &out)?;
    Ok((archived, write_results(&spec.archive, &out)?))
}

/// Trains one run unless it is finished (archived, or with an `eval.json`); resumes it from
/// its checkpoint when it was interrupted. Returns whether it trained.
///
/// `on_update` sees every update's metrics; what it does is reported on `out`.
pub fn train_run(
    spec: &Spec,
    planned: &PlannedRun,
    device: Device,
    mut on_update: impl FnMut(&UpdateMetrics, &TrainConfig),
    out: &mut dyn Write,
) -> Result<bool> {
    let run = planned.name.as_str();
    let dir = spec.runs.join(run);
    let busy = |out: &mut dyn Write| -> Result<bool> {
        writeln!(out, "== {run}: another process is training it; skipped")?;
        Ok(false)
    };
    let state = run_state(spec, run);
    match state {
        RunState::Archived | RunState::Finished => return Ok(false),
        RunState::Busy => return busy(out),
        RunState::Interrupted { .. } | RunState::Missing => {}
    }
    let task_file = spec.configs.join(format!("{}.toml", planned.setting.task));
    let arm = &spec.arms[&planned.arm];
    let config = spec.config(&planned.setting, arm, planned.seed)?;
    let resume = matches!(state, RunState::Interrupted { .. });
    let parked = matches!(state, RunState::Interrupted { parked: true, .. });
    if parked {
        copy_run_files(&parked_dir(spec, run), &dir)?;
    }
    writeln!(
        out,
        "== {run}: {} {}{}",
        if parked {
            "resuming the archive's parked checkpoint"
        } else if resume {
            "resuming"
        } else {
            "training"
        },
        if task_file.exists() {
            format!("with {}", task_file.display())
        } else {
            "with the default config".to_owned()
        },
        if arm.set.is_empty() {
            String::new()
        } else {
            format!(
                " and the arm's changes {}",
                toml::Value::Table(arm.set.clone())
            )
        }
    )?;
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let summary = match hcswarm_train::run::train(config, &dir, resume, device, &mut on_update) {
        Ok(summary) => summary,
        // Taken by another process since the check above.
        Err(hcswarm_train::TrainError::Busy { .. }) => return busy(out),
        Err(e) => return Err(e.into()),
    };
    let s = &summary.evaluation.stats;
    writeln!(
        out,
        "   {run}: {} env-steps in {:.0} s; {} episodes: steps {:.1}, success {:.0} %",
        summary.env_steps,
        summary.wall_s,
        s.episodes,
        s.steps_mean,
        s.success_rate * 100.0
    )?;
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
    /// `metrics.csv` does not say). `parked`: the checkpoint is only in the archive.
    Interrupted { env_steps: u64, parked: bool },
    /// Not started.
    Missing,
    /// Another process is training it now (it holds the run's lock).
    Busy,
}

fn run_state(spec: &Spec, run: &str) -> RunState {
    let dir = spec.runs.join(run);
    let parked = parked_dir(spec, run);
    if spec.archive.join(run).join("summary.json").exists() {
        RunState::Archived
    } else if hcswarm_train::run::is_training(&dir) {
        RunState::Busy
    } else if dir.join("eval.json").exists() {
        RunState::Finished
    } else if dir.join(CHECKPOINT_FILE).exists() {
        RunState::Interrupted {
            env_steps: recorded_steps(&dir),
            parked: false,
        }
    } else if parked.join(CHECKPOINT_FILE).exists() {
        RunState::Interrupted {
            env_steps: recorded_steps(&parked),
            parked: true,
        }
    } else {
        RunState::Missing
    }
}

/// Env-steps done at the last update `dir/metrics.csv` records (0 when it does not say).
fn recorded_steps(dir: &Path) -> u64 {
    std::fs::read_to_string(dir.join("metrics.csv"))
        .ok()
        .and_then(|m| last_value(&m, "env_steps").ok())
        .map_or(0, |v| v as u64)
}

/// The files a run resumes from: its checkpoint, config and metrics.
const RUN_FILES: [&str; 4] = [
    CHECKPOINT_FILE,
    "config.toml",
    "metrics.csv",
    "consensus.csv",
];

/// Where the archive parks run `run` (`SETTING/RUN`) until it is resumed.
fn parked_dir(spec: &Spec, run: &str) -> PathBuf {
    spec.archive.join(run).join(PARKED)
}

/// [`RUN_FILES`] of `from` that exist into `to`.
fn copy_run_files(from: &Path, to: &Path) -> Result<()> {
    std::fs::create_dir_all(to).with_context(|| format!("creating {}", to.display()))?;
    for file in RUN_FILES {
        let src = from.join(file);
        if src.exists() {
            std::fs::copy(&src, to.join(file))
                .with_context(|| format!("copying {} to {}", src.display(), to.display()))?;
        }
    }
    Ok(())
}

/// Parks every run of the spec that has a checkpoint but is not finished, the one being
/// trained now included (its checkpoint as last saved), in the archive
/// (`ARCHIVE/SETTING/RUN/parked`), so a machine without `runs` resumes it from there; a run
/// is unparked when archived. Returns how many it parked.
pub fn park(spec: &Spec, out: &mut dyn Write) -> Result<usize> {
    let mut parked = 0;
    for planned in spec.runs() {
        let run = planned.name.as_str();
        let dir = spec.runs.join(run);
        let unfinished = matches!(
            run_state(spec, run),
            RunState::Busy | RunState::Interrupted { parked: false, .. }
        );
        if !unfinished || !dir.join(CHECKPOINT_FILE).exists() {
            continue;
        }
        let to = parked_dir(spec, run);
        copy_run_files(&dir, &to)?;
        writeln!(
            out,
            "parked {run} ({} of {} env-steps) in {}",
            recorded_steps(&to),
            planned.setting.steps,
            to.display()
        )?;
        parked += 1;
    }
    Ok(parked)
}

/// One archived run's measured cost: wall seconds per env-step and robot.
struct Measured {
    setting: String,
    arm: String,
    algo: Option<hcswarm_train::Algorithm>,
    per_robot_step: f64,
}

/// Every archived run's measured cost in `archive`, read once per plan.
fn measured_runs(archive: &Path) -> Vec<Measured> {
    let mut out = Vec::new();
    for setting in subdirs(archive).unwrap_or_default() {
        let setting_name = dir_name(&setting);
        let Some((_, agents)) = Setting::task_and_robots(&setting_name) else {
            continue;
        };
        let agents = agents as f64;
        for run in subdirs(&setting).unwrap_or_default() {
            let Some(r) = std::fs::read_to_string(run.join("summary.json"))
                .ok()
                .and_then(|t| serde_json::from_str::<RunResult>(&t).ok())
                .filter(|r| r.env_steps > 0)
            else {
                continue;
            };
            let run_name = dir_name(&run);
            let arm = run_name
                .rsplit_once("-s")
                .map_or(run_name.as_str(), |(a, _)| a)
                .to_owned();
            let algo = std::fs::read_to_string(run.join("config.toml"))
                .ok()
                .and_then(|t| TrainConfig::from_toml_str(&t).ok())
                .map(|c| c.algo);
            out.push(Measured {
                setting: setting_name.clone(),
                arm,
                algo,
                per_robot_step: r.wall_s / r.env_steps as f64 / agents,
            });
        }
    }
    out
}

/// Seconds per env-step of `planned`, from the measured runs: the same setting and arm,
/// else the same arm on any setting, else any run of the same algorithm, scaled by the
/// team size (a step of N robots costs about N robot-steps). The spec's own archive is
/// searched first and `estimate_from` only where it has no match at all, because another
/// protocol's runs may cost differently per step (trained without the filter, say).
/// `None` with nothing measured.
fn seconds_per_env_step(measured: &[Vec<Measured>], planned: &PlannedRun) -> Option<f64> {
    let setting = planned.setting.to_string();
    let tiers: [&dyn Fn(&Measured) -> bool; 3] = [
        &|m| m.setting == setting && m.arm == planned.arm,
        &|m| m.arm == planned.arm,
        &|m| m.algo == Some(planned.algo),
    ];
    measured
        .iter()
        .flat_map(|archive| tiers.iter().map(move |keep| (archive, keep)))
        .map(|(archive, keep)| {
            archive
                .iter()
                .filter(|m| keep(m))
                .map(|m| m.per_robot_step)
                .collect::<Vec<_>>()
        })
        .find(|v| !v.is_empty())
        .map(|pick| mean(&pick) * planned.setting.agents as f64)
}

fn hours(seconds: f64) -> String {
    if seconds < 3600.0 {
        format!("{:.0} min", seconds / 60.0)
    } else {
        format!("{:.1} h", seconds / 3600.0)
    }
}

/// Wall seconds a run has already trained: its archived summary's, else its last update's.
fn spent_seconds(spec: &Spec, run: &str) -> f64 {
    let summary = std::fs::read_to_string(spec.archive.join(run).join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<RunResult>(&t).ok())
        .map(|r| r.wall_s);
    summary
        .or_else(|| {
            [spec.runs.join(run), parked_dir(spec, run)]
                .iter()
                .find_map(|dir| {
                    let metrics = std::fs::read_to_string(dir.join("metrics.csv")).ok()?;
                    last_value(&metrics, "wall_s").ok()
                })
        })
        .unwrap_or(0.0)
}

/// What a call would do, one line per run with the time left estimated from measured
/// throughput, a total per stage, and the env-steps left; with the spec's `budget_hours`,
/// where the budget ends (the hours already spent on its runs count). Changes nothing.
pub fn plan(spec: &Spec) -> String {
    let mut lines = Vec::new();
    let budget_s = spec.budget_hours.map(|h| h * 3600.0);
    let spent_s: f64 = spec
        .runs()
        .iter()
        .map(|r| spent_seconds(spec, &r.name))
        .sum();
    let mut over_budget = false;
    let (mut to_train, mut left) = (0, 0u64);
    let (mut total_s, mut unknown) = (0.0, 0usize);
    let mut stage_s: Vec<(String, f64, usize)> = Vec::new();
    // One list per archive, in search order: the spec's own first.
    let measured: Vec<Vec<Measured>> = std::iter::once(&spec.archive)
        .chain(&spec.estimate_from)
        .map(|archive| measured_runs(archive))
        .collect();
    for planned in spec.runs() {
        let (setting, run) = (planned.setting, planned.name.as_str());
        if stage_s.last().is_none_or(|(s, _, _)| *s != planned.stage) {
            stage_s.push((planned.stage.clone(), 0.0, 0));
            lines.push(format!("-- stage {}", planned.stage));
        }
        let mut estimate = |steps: u64| match seconds_per_env_step(&measured, &planned) {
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
            RunState::Interrupted { env_steps, parked } => {
                let done = env_steps.min(setting.steps);
                to_train += 1;
                left += setting.steps - done;
                format!(
                    "resume from its {}checkpoint ({done} of {} env-steps done){}",
                    if parked { "parked " } else { "" },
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
        if let Some(b) = budget_s
            && !over_budget
            && spent_s + total_s > b
        {
            over_budget = true;
            lines.push(format!(
                "-- the budget of {} ends here: this run and those below do not fit",
                hours(b)
            ));
        }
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
    if let Some(b) = budget_s {
        let over = spent_s + total_s - b;
        lines.push(format!(
            "budget {}: {} spent, {}",
            hours(b),
            hours(spent_s),
            if over > 0.0 {
                format!("about {} over", hours(over))
            } else {
                format!("about {} to spare", hours(-over))
            }
        ));
    }
    lines.join("\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Archives `dir/run` as a finished run of `env_steps` that took `wall_s`.
    fn archive_run(dir: &Path, run: &str, wall_s: f64, env_steps: u64) {
        let done = dir.join(run);
        std::fs::create_dir_all(&done).unwrap();
        let result = RunResult {
            wall_s,
            env_steps,
            steps: 10.0,
            success: 1.0,
            steps_safe: 10.0,
            success_safe: 1.0,
            distance_safe: 1.0,
        };
        std::fs::write(
            done.join("summary.json"),
            serde_json::to_string(&result).unwrap(),
        )
        .unwrap();
    }

    #[test]
    fn the_estimate_prefers_the_specs_own_archive_to_estimate_from() {
        let dir = tempfile::tempdir().unwrap();
        let (own, other) = (dir.path().join("own"), dir.path().join("other"));
        // The other protocol ran the same setting and arms at a tenth of the cost.
        archive_run(&other, "rendezvous-2/mappo-s1", 360.0, 1000);
        archive_run(&other, "rendezvous-2/happo-s1", 360.0, 1000);
        let spec = |own_runs: &str| -> Spec {
            toml::from_str(&format!(
                r#"runs = "{}"
archive = "{}"
estimate_from = ["{}"]
[arms.mappo]
algo = "mappo"
[arms.happo]
algo = "happo"

[[stage]]
name = "only"
settings = ["rendezvous:2:1000"]
arms = ["{own_runs}"]
seeds = [2]
"#,
                dir.path().join("runs").display(),
                own.display(),
                other.display()
            ))
            .unwrap()
        };
        // Nothing of its own yet: the other archive's hour-tenth is the estimate.
        let plan = plan(&spec("mappo"));
        assert!(plan.contains("rendezvous-2/mappo-s2"), "{plan}");
        assert!(plan.contains("about 6 min"), "{plan}");
        // An own run of the arm on another setting wins over the other archive's
        // exact match: 2 h for 1000 env-steps of 4 robots is 1 h for 2 robots.
        archive_run(&own, "rendezvous-4/happo-s1", 7200.0, 1000);
        let plan = super::plan(&spec("happo"));
        assert!(plan.contains("rendezvous-2/happo-s2"), "{plan}");
        assert!(plan.contains("about 1.0 h"), "{plan}");
        // Where the own archive has nothing of the arm or its algorithm, the other one counts.
        let plan = super::plan(&spec("mappo"));
        assert!(plan.contains("about 6 min"), "{plan}");
    }

    #[test]
    fn the_plan_marks_where_the_budget_ends_counting_the_hours_spent() {
        let dir = tempfile::tempdir().unwrap();
        let archive = dir.path().join("archive");
        // One archived run: an hour for 1000 env-steps of 2 robots.
        archive_run(&archive, "rendezvous-2/mappo-s1", 3600.0, 1000);
        let spec = |budget: &str| -> Spec {
            toml::from_str(&format!(
                r#"runs = "{}"
archive = "{}"
{budget}
[arms.mappo]
algo = "mappo"

[[stage]]
name = "only"
settings = ["rendezvous:2:1000"]
arms = ["mappo"]
seeds = [1, 2, 3, 4]
"#,
                dir.path().join("runs").display(),
                archive.display()
            ))
            .unwrap()
        };
        // Spent 1 h; seeds 2, 3, 4 an hour each: seed 3 is the first past 2.5 h.
        let plan = plan(&spec("budget_hours = 2.5"));
        let lines: Vec<&str> = plan.lines().collect();
        let at = |prefix: &str| lines.iter().position(|l| l.starts_with(prefix)).unwrap();
        let marker = at("-- the budget of 2.5 h ends here");
        assert_eq!(marker, at("rendezvous-2/mappo-s3") - 1, "{plan}");
        assert!(at("rendezvous-2/mappo-s2") < marker, "{plan}");
        assert!(
            plan.ends_with("budget 2.5 h: 1.0 h spent, about 1.5 h over"),
            "{plan}"
        );
        let plan = super::plan(&spec("budget_hours = 10"));
        assert!(!plan.contains("ends here"), "{plan}");
        assert!(plan.ends_with("about 6.0 h to spare"), "{plan}");
        assert!(!super::plan(&spec("")).contains("budget"));
    }
}
