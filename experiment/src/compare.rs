//! What the results say beyond the means: each setting's room for cooperation captured
//! (against its scripted baselines on the same starts), and HC-MARL against the best
//! baseline and its own controls, with bootstrap intervals over seeds.

use crate::Setting;
use crate::archive::{EVAL_EPISODES, EVAL_SEED, Group, mean, settings_of};
use anyhow::{Context, Result};
use hcswarm_sim::evaluate;
use hcswarm_sim::{LocalPolicy, OraclePolicy, TaskConfig, TeamPolicy};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// A setting's scripted baselines through the filter, on the starts every run is evaluated
/// on ([`EVAL_EPISODES`] episodes from [`EVAL_SEED`]); `ARCHIVE/SETTING/baselines.json`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Baselines {
    /// Steps to complete of the local policy (what each robot does with its own view).
    pub local_steps_safe: f64,
    /// Steps to complete of the oracle (one that sees the whole state).
    pub oracle_steps_safe: f64,
}

impl Baselines {
    /// The share of the room between the local baseline and the oracle that `steps_safe`
    /// captures: 0 at the local baseline, 1 at the oracle; `None` when there is no room.
    pub fn room_captured(&self, steps_safe: f64) -> Option<f64> {
        let room = self.local_steps_safe - self.oracle_steps_safe;
        (room > 0.0).then(|| (self.local_steps_safe - steps_safe) / room)
    }
}

/// The baselines of `setting` (a `TASK-N` directory of `archive`): read from its
/// `baselines.json`, else evaluated now and written there.
pub fn baselines(archive: &Path, setting: &str) -> Result<Baselines> {
    let path = archive.join(setting).join("baselines.json");
    if path.exists() {
        let text = std::fs::read_to_string(&path)?;
        return serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()));
    }
    let (task, agents) = Setting::task_and_robots(setting)
        .with_context(|| format!("{setting:?} is not a TASK-N setting"))?;
    let config = TaskConfig::new(task, agents);
    let steps = |policy: &mut dyn TeamPolicy, name: &str| -> Result<f64> {
        let report = evaluate(policy, name, config.clone(), EVAL_EPISODES, EVAL_SEED, true)?;
        Ok(report.stats.steps_mean)
    };
    let b = Baselines {
        local_steps_safe: steps(&mut LocalPolicy::new(), "local")?,
        oracle_steps_safe: steps(&mut OraclePolicy::new(), "oracle")?,
    };
    std::fs::create_dir_all(path.parent().expect("a setting directory"))?;
    std::fs::write(&path, serde_json::to_string_pretty(&b)? + "\n")?;
    Ok(b)
}

/// Resamples drawn for each bootstrap interval.
pub const BOOTSTRAP_DRAWS: usize = 10_000;

/// The difference of means `mean(a) - mean(b)` and its 95 % percentile bootstrap interval:
/// each group's seeds resampled with replacement, `draws` times, from a fixed seed.
pub fn bootstrap_difference(a: &[f64], b: &[f64], draws: usize, seed: u64) -> (f64, f64, f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut resampled_mean = |v: &[f64]| -> f64 {
        (0..v.len())
            .map(|_| v[rng.random_range(0..v.len())])
            .sum::<f64>()
            / v.len() as f64
    };
    let mut d: Vec<f64> = (0..draws)
        .map(|_| resampled_mean(a) - resampled_mean(b))
        .collect();
    d.sort_by(f64::total_cmp);
    let at = |q: f64| d[((q * (draws - 1) as f64).round() as usize).min(draws - 1)];
    (mean(a) - mean(b), at(0.025), at(0.975))
}

/// The arms HC-MARL is held against in a setting: the better baseline (fewer steps through
/// the filter), then its two controls, then its ablations in name order.
const BASELINES: [&str; 2] = ["mappo", "happo"];
const CONTROLS: [&str; 2] = ["hcmarl-k1", "hcmarl-frozen"];
/// The control whose consensus input is a constant: K = 1 of the class-count ablation.
const CONSTANT_INPUT: &str = "hcmarl-k1";

/// A setting's arm with a spread: its group when it has two seeds or more.
fn with_spread<'a>(
    groups: &'a BTreeMap<String, Group>,
    setting: &str,
    arm: &str,
) -> Option<&'a Group> {
    groups
        .get(&format!("{setting}/{arm}"))
        .filter(|g| g.steps_safe.len() >= 2)
}

/// HC-MARL's ablation arms in `setting` with a spread: every `hcmarl-*` arm but the controls.
fn ablations<'a>(
    groups: &'a BTreeMap<String, Group>,
    setting: &'a str,
) -> impl Iterator<Item = (&'a str, &'a Group)> {
    let prefix = format!("{setting}/");
    groups
        .keys()
        .filter_map(move |key| key.strip_prefix(&prefix))
        .filter(|arm| arm.starts_with("hcmarl-") && !CONTROLS.contains(arm))
        .filter_map(move |arm| with_spread(groups, setting, arm).map(|g| (arm, g)))
}

/// One row: `a` minus `b` in steps through the filter, its interval, and which is faster
/// where the interval is clear of zero (`names`: what to say when `a` is, when `b` is).
fn row(setting: &str, arm: &str, a: &Group, b: &Group, names: [&str; 2]) -> String {
    let (d, lo, hi) =
        bootstrap_difference(&a.steps_safe, &b.steps_safe, BOOTSTRAP_DRAWS, EVAL_SEED);
    let reading = if hi < 0.0 {
        names[0]
    } else if lo > 0.0 {
        names[1]
    } else {
        "within the spread"
    };
    format!(
        "| {setting} | {arm} | {} vs {} | {d:+.1} | [{lo:+.1}, {hi:+.1}] | {reading} |",
        a.steps_safe.len(),
        b.steps_safe.len(),
    )
}

/// `lines` under `heading` as a markdown table; empty when there are none.
fn table(heading: &str, lines: Vec<String>) -> String {
    if lines.is_empty() {
        return String::new();
    }
    let mut table = vec![heading.to_owned(), "|---|---|---|---|---|---|".to_owned()];
    table.extend(lines);
    table.join("\n") + "\n"
}

/// The significance table (markdown): per setting where HC-MARL has two seeds or more, its
/// steps through the filter against the better of MAPPO and HAPPO, each control and each
/// ablation arm, as a difference of means over seeds with a 95 % bootstrap interval. Empty
/// when no setting has such a pair.
pub fn significance_table(groups: &BTreeMap<String, Group>) -> String {
    let mut lines = Vec::new();
    for setting in settings_of(groups) {
        let group = |arm: &str| with_spread(groups, setting, arm);
        let Some(hcmarl) = group("hcmarl") else {
            continue;
        };
        let best = BASELINES
            .iter()
            .filter_map(|a| group(a).map(|g| (*a, g)))
            .min_by(|x, y| mean(&x.1.steps_safe).total_cmp(&mean(&y.1.steps_safe)));
        let others = best
            .into_iter()
            .chain(CONTROLS.iter().filter_map(|a| group(a).map(|g| (*a, g))))
            .chain(ablations(groups, setting));
        for (arm, other) in others {
            let names = ["HC-MARL faster", "HC-MARL slower"];
            lines.push(row(setting, arm, hcmarl, other, names));
        }
    }
    table(
        "| setting | HC-MARL against | seeds | steps through the filter, HC-MARL minus it | 95 % bootstrap interval | reading |",
        lines,
    )
}

/// The ablations against the constant input (markdown): per setting, each ablation arm's
/// steps through the filter minus `hcmarl-k1`'s (K = 1, the class-count ablation's floor),
/// with a 95 % bootstrap interval. Empty when no setting has both with two seeds or more.
pub fn ablation_table(groups: &BTreeMap<String, Group>) -> String {
    let mut lines = Vec::new();
    for setting in settings_of(groups) {
        let Some(constant) = with_spread(groups, setting, CONSTANT_INPUT) else {
            continue;
        };
        for (arm, ablation) in ablations(groups, setting) {
            let names = ["the ablation faster", "the ablation slower"];
            lines.push(row(setting, arm, ablation, constant, names));
        }
    }
    table(
        "| setting | ablation | seeds | steps through the filter, the ablation minus the constant input | 95 % bootstrap interval | reading |",
        lines,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn room_captured_runs_from_the_local_baseline_to_the_oracle() {
        let b = Baselines {
            local_steps_safe: 600.0,
            oracle_steps_safe: 200.0,
        };
        assert_eq!(b.room_captured(600.0), Some(0.0));
        assert_eq!(b.room_captured(200.0), Some(1.0));
        assert_eq!(b.room_captured(500.0), Some(0.25));
        assert_eq!(b.room_captured(700.0), Some(-0.25), "worse than local");
        let none = Baselines {
            local_steps_safe: 14.0,
            oracle_steps_safe: 14.0,
        };
        assert_eq!(none.room_captured(13.0), None);
    }

    #[test]
    fn the_bootstrap_interval_separates_distinct_groups_and_spans_overlapping_ones() {
        let fast = [400.0, 410.0, 395.0, 405.0, 402.0];
        let slow = [600.0, 590.0, 610.0, 605.0, 598.0];
        let (d, lo, hi) = bootstrap_difference(&fast, &slow, BOOTSTRAP_DRAWS, 1);
        assert!((d - (402.4 - 600.6)).abs() < 1e-9);
        assert!(lo <= d && d <= hi && hi < 0.0, "{lo} {d} {hi}");
        let (_, lo, hi) = bootstrap_difference(&fast, &[390.0, 420.0, 400.0], BOOTSTRAP_DRAWS, 1);
        assert!(lo < 0.0 && hi > 0.0, "{lo} {hi}");
        // The same seed, the same interval.
        assert_eq!(
            bootstrap_difference(&fast, &slow, 1000, 7),
            bootstrap_difference(&fast, &slow, 1000, 7)
        );
    }

    fn group(steps_safe: &[f64]) -> Group {
        Group {
            steps_safe: steps_safe.to_vec(),
            ..Default::default()
        }
    }

    /// Groups keyed `SETTING/ARM`, each with its seeds' steps through the filter.
    fn groups(arms: &[(&str, &[f64])]) -> BTreeMap<String, Group> {
        arms.iter()
            .map(|(key, steps)| (key.to_string(), group(steps)))
            .collect()
    }

    #[test]
    fn hcmarl_is_held_against_the_better_baseline_its_controls_and_its_ablations() {
        let groups = groups(&[
            ("predator-prey-3/hcmarl", &[400.0, 410.0, 405.0]),
            ("predator-prey-3/mappo", &[500.0, 520.0, 510.0]),
            ("predator-prey-3/happo", &[450.0, 700.0, 600.0]),
            ("predator-prey-3/hcmarl-k1", &[390.0, 420.0, 400.0]),
            // One seed is not a spread: left out.
            ("predator-prey-3/hcmarl-frozen", &[300.0]),
            ("predator-prey-3/hcmarl-m5", &[300.0]),
            ("predator-prey-3/hcmarl-k8", &[600.0, 590.0, 610.0]),
            ("rendezvous-10/mappo", &[150.0, 151.0]),
            ("rendezvous-10/hcmarl-k8", &[150.0, 151.0]),
        ]);
        let table = significance_table(&groups);
        let rows: Vec<&str> = table.lines().skip(2).collect();
        assert_eq!(rows.len(), 3, "{table}");
        assert!(
            rows[0].starts_with("| predator-prey-3 | mappo | 3 vs 3 | -105.0 |"),
            "MAPPO is the better baseline (510 against 583): {table}"
        );
        assert!(rows[0].ends_with("| HC-MARL faster |"), "{table}");
        assert!(
            rows[1].starts_with("| predator-prey-3 | hcmarl-k1 |"),
            "{table}"
        );
        assert!(rows[1].ends_with("| within the spread |"), "{table}");
        assert!(
            rows[2].starts_with("| predator-prey-3 | hcmarl-k8 | 3 vs 3 | -195.0 |"),
            "an ablation arm with a spread, after the controls: {table}"
        );
        assert!(rows[2].ends_with("| HC-MARL faster |"), "{table}");
        assert_eq!(significance_table(&BTreeMap::new()), "");
    }

    #[test]
    fn each_ablation_is_held_against_the_constant_input() {
        let groups = groups(&[
            ("predator-prey-3/hcmarl-k1", &[390.0, 420.0, 400.0]),
            ("predator-prey-3/hcmarl-k8", &[600.0, 590.0, 610.0]),
            ("predator-prey-3/hcmarl-m5", &[380.0, 430.0, 410.0]),
            // Neither HC-MARL, a control nor a baseline is an ablation; one seed is no spread.
            ("predator-prey-3/hcmarl", &[400.0, 410.0]),
            ("predator-prey-3/hcmarl-frozen", &[500.0, 510.0]),
            ("predator-prey-3/mappo", &[500.0, 510.0]),
            ("predator-prey-3/hcmarl-k16", &[300.0]),
            // No constant input here: no rows.
            ("rendezvous-10/hcmarl-k8", &[150.0, 151.0]),
        ]);
        let table = ablation_table(&groups);
        let rows: Vec<&str> = table.lines().skip(2).collect();
        assert_eq!(rows.len(), 2, "{table}");
        assert!(
            rows[0].starts_with("| predator-prey-3 | hcmarl-k8 | 3 vs 3 | +196.7 |"),
            "{table}"
        );
        assert!(rows[0].ends_with("| the ablation slower |"), "{table}");
        assert!(
            rows[1].starts_with("| predator-prey-3 | hcmarl-m5 |"),
            "{table}"
        );
        assert!(rows[1].ends_with("| within the spread |"), "{table}");
        assert_eq!(ablation_table(&BTreeMap::new()), "");
    }

    #[test]
    fn baselines_are_evaluated_once_then_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let b = baselines(dir.path(), "rendezvous-3").unwrap();
        assert!(
            b.local_steps_safe >= 1.0 && b.oracle_steps_safe >= 1.0,
            "{b:?}"
        );
        assert!(b.oracle_steps_safe <= b.local_steps_safe + 5.0, "{b:?}");
        let path = dir.path().join("rendezvous-3/baselines.json");
        let written: Baselines =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        assert_eq!(written, b);
        // Read back, not evaluated again.
        let fake = Baselines {
            local_steps_safe: 1.0,
            oracle_steps_safe: 0.5,
        };
        std::fs::write(&path, serde_json::to_string(&fake).unwrap()).unwrap();
        assert_eq!(baselines(dir.path(), "rendezvous-3").unwrap(), fake);
        assert!(baselines(dir.path(), "tag-3").is_err());
    }
}
