//! The archive of finished runs: evaluation, summaries, thinned metrics, the results table
//! and the curves.

use crate::compare::Baselines;
use crate::policy::{bundle_policy, plot_runs};
use anyhow::{Context, Result};
use hcswarm_sim::{EvalReport, evaluate};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Most rows of an archived `metrics.csv` (the last update is always kept).
pub const CURVE_ROWS: usize = 250;
/// Episodes of the evaluation every archived run gets, without and through the filter.
pub const EVAL_EPISODES: usize = 50;
/// Seed of that evaluation: the same starts for every run.
pub const EVAL_SEED: u64 = 1;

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
    /// Metres each robot travelled per episode through the filter (0 in summaries made
    /// before it was measured).
    #[serde(default)]
    pub distance_safe: f64,
}

/// Where results.md, results.json and the curves go: the archive's parent.
pub fn results_dir(archive: &Path) -> PathBuf {
    match archive.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_owned(),
        _ => PathBuf::from("."),
    }
}

/// The last component of a directory from [`subdirs`].
pub(crate) fn dir_name(dir: &Path) -> String {
    dir.file_name()
        .expect("a directory entry has a name")
        .to_string_lossy()
        .into_owned()
}

/// Sorted subdirectories of `dir` (none when it does not exist).
pub(crate) fn subdirs(dir: &Path) -> Result<Vec<PathBuf>> {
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

/// The directory under `ARCHIVE/SETTING/RUN` that holds an interrupted run's checkpoint,
/// config and metrics until it is resumed and archived.
pub(crate) const PARKED: &str = "parked";

/// Evaluates every finished run in `runs` that is not archived yet (its bundle on
/// [`EVAL_EPISODES`] seeded episodes, both ways; kept as `eval50.json`) and archives it,
/// with its bundle when its name (`ARM-sSEED`) is in `bundles`. Returns how many it archived.
pub(crate) fn archive_finished(
    runs: &Path,
    archive: &Path,
    bundles: &[String],
    out: &mut dyn std::io::Write,
) -> Result<usize> {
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
            if bundles.contains(&dir_name(&dir)) {
                copy_files(&dir.join("bundle"), &dst.join("bundle"))?;
            }
            // Finished: its parked checkpoint, if it had one, is no longer needed.
            let parked = dst.join(PARKED);
            if parked.exists() {
                std::fs::remove_dir_all(&parked)
                    .with_context(|| format!("removing {}", parked.display()))?;
            }
            std::fs::write(
                dst.join("summary.json"),
                serde_json::to_string_pretty(&result)? + "\n",
            )?;
            writeln!(out, "archived {}", dst.display())?;
            archived += 1;
        }
    }
    Ok(archived)
}

/// Every file of `from` (a bundle: manifest and ONNX models, no subdirectories) into `to`.
fn copy_files(from: &Path, to: &Path) -> Result<()> {
    std::fs::create_dir_all(to).with_context(|| format!("creating {}", to.display()))?;
    for entry in std::fs::read_dir(from).with_context(|| format!("reading {}", from.display()))? {
        let path = entry?.path();
        if path.is_file() {
            let name = path.file_name().expect("a file has a name");
            std::fs::copy(&path, to.join(name))
                .with_context(|| format!("copying {} to {}", path.display(), to.display()))?;
        }
    }
    Ok(())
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
        distance_safe: safe.stats.distance_per_robot_mean,
    })
}

/// Column `name` of the last update in `metrics.csv`.
pub(crate) fn last_value(metrics: &str, name: &str) -> Result<f64> {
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
pub(crate) fn redraw_curves(archive: &Path, out: &Path) -> Result<()> {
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
        // The builders' convergence, from the runs whose metrics have it.
        let dino: Vec<PathBuf> = hcmarl
            .iter()
            .filter(|d| {
                std::fs::read_to_string(d.join("metrics.csv")).is_ok_and(|m| {
                    m.lines()
                        .next()
                        .is_some_and(|h| h.contains("dino_vs_uniform"))
                })
            })
            .cloned()
            .collect();
        if !dino.is_empty() {
            plot_runs(
                &dino,
                "dino_vs_uniform",
                &out.join(format!("{name}-dino_curves.svg")),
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
    /// Metres per robot and episode through the filter, of the runs that measured it.
    pub distance_safe: Vec<f64>,
    pub wall: Vec<f64>,
    pub env_steps: Vec<u64>,
}

/// The settings of `groups` (keyed `SETTING/ALGO`), each once, in order.
pub(crate) fn settings_of(groups: &BTreeMap<String, Group>) -> BTreeSet<&str> {
    groups
        .keys()
        .filter_map(|k| k.split_once('/').map(|(s, _)| s))
        .collect()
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
            if r.distance_safe > 0.0 {
                g.distance_safe.push(r.distance_safe);
            }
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
/// of each seed's evaluation mean, the room captured through the filter (against the
/// setting's `baselines`, where known), success, and mean wall time.
pub fn results_table(
    groups: &BTreeMap<String, Group>,
    baselines: &BTreeMap<String, Baselines>,
    uncurved: &[String],
) -> String {
    let mut lines = vec![
        "| setting | algorithm | seeds | env-steps | steps to complete | through the filter | room captured through the filter | success | success through the filter | distance per robot through the filter (m) | wall (min) |".to_owned(),
        "|---|---|---|---|---|---|---|---|---|---|---|".to_owned(),
    ];
    for (key, g) in groups {
        let (setting, algo) = key.split_once('/').unwrap_or((key, ""));
        let env_steps = g.env_steps.iter().copied().max().unwrap_or(0);
        let room = baselines
            .get(setting)
            .and_then(|b| {
                g.steps_safe
                    .iter()
                    .map(|&s| b.room_captured(s))
                    .collect::<Option<Vec<f64>>>()
            })
            .map_or_else(|| "–".to_owned(), |r| format!("{:.0} %", 100.0 * mean(&r)));
        // Only where every seed measured it: a mean of some seeds would mislead.
        let distance = if g.distance_safe.len() == g.steps_safe.len() {
            format!("{:.2}", mean(&g.distance_safe))
        } else {
            "–".to_owned()
        };
        lines.push(format!(
            "| {setting} | {algo} | {} | {} | {} | {} | {room} | {} | {} | {distance} | {:.1} |",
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
    if !baselines.is_empty() {
        lines.push(String::new());
        lines.push(
            "Room captured: (local baseline - learned) / (local baseline - oracle), in steps to complete through the filter on the same 50 starts, per seed then averaged; the baselines:".to_owned(),
        );
        lines.push(String::new());
        lines.push("| setting | local baseline | oracle |".to_owned());
        lines.push("|---|---|---|".to_owned());
        for (setting, b) in baselines {
            lines.push(format!(
                "| {setting} | {:.1} | {:.1} |",
                b.local_steps_safe, b.oracle_steps_safe
            ));
        }
    }
    lines.join("\n") + "\n"
}

/// Writes results.md and results.json in `out` from the archive; returns the table.
pub(crate) fn write_results(archive: &Path, out: &Path) -> Result<String> {
    let (groups, uncurved) = read_archive(archive)?;
    let baselines = settings_of(&groups)
        .into_iter()
        .map(|s| Ok((s.to_owned(), crate::compare::baselines(archive, s)?)))
        .collect::<Result<BTreeMap<_, _>>>()?;
    let mut table = results_table(&groups, &baselines, &uncurved);
    let comparisons = [
        (
            "HC-MARL against the better baseline, its controls and its ablations (steps to complete through the filter; a negative difference is fewer steps):",
            crate::compare::significance_table(&groups),
        ),
        (
            "HC-MARL's ablations against its constant-input control (K = 1; steps to complete through the filter; a negative difference is fewer steps):",
            crate::compare::ablation_table(&groups),
        ),
    ];
    for (heading, comparison) in comparisons {
        if !comparison.is_empty() {
            table.push_str(&format!("\n{heading}\n\n{comparison}"));
        }
    }
    std::fs::create_dir_all(out)?;
    std::fs::write(out.join("results.md"), &table)?;
    std::fs::write(
        out.join("results.json"),
        serde_json::to_string_pretty(&groups)? + "\n",
    )?;
    Ok(table)
}

pub(crate) fn mean(v: &[f64]) -> f64 {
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
    use crate::Setting;
    use hcswarm_core::Task;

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
        assert_eq!(
            Setting::task_and_robots(&s.to_string()),
            Some((Task::PredatorPrey, 3))
        );
        assert_eq!(Setting::task_and_robots("tag-3"), None);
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
            distance_per_robot_mean: steps / 100.0,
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
                success_safe: 0.9,
                distance_safe: 3.0,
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
                // Rendezvous's run predates the measure.
                distance_safe: if run.starts_with("rendezvous") {
                    0.0
                } else {
                    steps / 50.0
                },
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
        let baselines = BTreeMap::from([(
            "navigation-3".to_owned(),
            Baselines {
                local_steps_safe: 400.0,
                oracle_steps_safe: 200.0,
            },
        )]);
        let table = results_table(&groups, &baselines, &uncurved);
        let rows: Vec<&str> = table.lines().collect();
        // se = sqrt(((-10)^2 + 0 + 10^2) / 2 / 3) = 5.77; room (400 - 2 * steps) / 200.
        assert_eq!(
            rows[2],
            "| navigation-3 | mappo | 3 | 2e+07 | 190.0 ± 5.8 | 380.0 ± 11.5 | 10 % | 83 % | 42 % | 3.80 | 10.0 |"
        );
        assert_eq!(
            rows[3],
            "| rendezvous-3 | hcmarl | 1 | 2e+07 | 12.0 (1 seed) | 24.0 (1 seed) | – | 100 % | 50 % | – | 10.0 |"
        );
        assert!(rows[5].ends_with("navigation-3/mappo-s3."), "{table}");
        assert!(
            table.ends_with("| navigation-3 | 400.0 | 200.0 |\n"),
            "{table}"
        );
    }
}
