//! The protocol: settings, arms and stages, and the config of each run.

use anyhow::{Context, Result};
use hcswarm_core::Task;
use hcswarm_train::{Algorithm, TrainConfig};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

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

impl Setting {
    /// The task and team size of a setting's directory name, `TASK-N` (what `Display`
    /// writes, less the budget).
    pub fn task_and_robots(dir: &str) -> Option<(Task, usize)> {
        let (task, n) = dir.rsplit_once('-')?;
        Some((task.parse().ok()?, n.parse().ok()?))
    }
}

impl fmt::Display for Setting {
    /// The setting's directory name, `TASK-N`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}-{}", self.task, self.agents)
    }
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
    /// Hours of training the whole protocol may take on this machine, runs done included:
    /// the dry run marks the first run that would not fit.
    #[serde(default)]
    pub budget_hours: Option<f64>,
    /// Runs (`ARM-sSEED`, in every setting) whose bundle the archive keeps beside their
    /// summary (`ARCHIVE/SETTING/RUN/bundle`), so a setting's bundle outlives the runs'
    /// directory. Others keep theirs only under `runs`.
    #[serde(default)]
    pub bundles: Vec<String>,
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
        spec.check(path)?;
        Ok(spec)
    }

    /// What [`Spec::read`] checks: the per-task configs' folder exists (a missing one would
    /// silently train every run on the defaults), every stage's settings parse and name known
    /// arms, and every arm's changes give a valid config.
    fn check(&self, path: &Path) -> Result<()> {
        anyhow::ensure!(
            self.configs.is_dir(),
            "{}: the per-task configs' folder {} does not exist (relative paths are from where \
             `hcswarm experiment` runs)",
            path.display(),
            self.configs.display()
        );
        for (name, arm) in &self.arms {
            hcswarm_core::check_chunk("arm name", name)?;
            // Any setting will do: the changes must give a valid config on their own.
            let probe = Setting {
                task: Task::Rendezvous,
                agents: 3,
                steps: 1 << 30,
            };
            self.config(&probe, arm, 1)
                .with_context(|| format!("{}: arm {name}", path.display()))?;
        }
        for stage in &self.stage {
            for arm in &stage.arms {
                anyhow::ensure!(
                    self.arms.contains_key(arm),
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
        Ok(())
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_committed_specs_are_valid_and_their_configs_exist() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let mut checked = 0;
        for entry in std::fs::read_dir(root.join("experiments")).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_none_or(|e| e != "toml") {
                continue;
            }
            let text = std::fs::read_to_string(&path).unwrap();
            let mut spec: Spec = toml::from_str(&text).unwrap();
            // The specs' paths are from the repository's root, where `hcswarm experiment` runs.
            spec.configs = root.join(&spec.configs);
            spec.check(&path).unwrap();
            assert!(!spec.runs().is_empty(), "{}", path.display());
            checked += 1;
        }
        assert!(checked >= 2, "experiments/ holds the committed protocols");
    }

    #[test]
    fn a_spec_whose_configs_folder_is_missing_is_refused() {
        let spec: Spec = toml::from_str(
            r#"runs = "runs"
archive = "archive"
configs = "no/such/folder"

[arms.mappo]
algo = "mappo"

[[stage]]
name = "only"
settings = ["rendezvous:2:1000"]
arms = ["mappo"]
seeds = [1]
"#,
        )
        .unwrap();
        let err = spec.check(Path::new("spec.toml")).unwrap_err().to_string();
        assert!(err.contains("no/such/folder"), "{err}");
    }
}
