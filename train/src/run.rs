//! A training run on disk: `DIR/config.toml`, `DIR/metrics.csv` (one row per update),
//! `DIR/checkpoint.mpk`, and after the last update `DIR/eval.json`, `DIR/bundle/` and
//! `DIR/learning_curve.svg`; HC-MARL runs add `DIR/consensus.csv` (class usage and agreement
//! per layer and update) and `DIR/agreement_curve.svg`.

use crate::TrainError;
use crate::checkpoint::{CHECKPOINT_FILE, Checkpoint, io_error};
use crate::config::TrainConfig;
use crate::config::task_config;
use crate::eval::CheckpointPolicy;
use crate::export::{BundleId, export_bundle};
use crate::plot::{Curve, plot_learning_curves};
use crate::trainer::{Trainer, UpdateMetrics};
use burn::tensor::Device;
use hcswarm_sim::{EvalReport, evaluate};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Columns of `metrics.csv`, in order.
pub const METRICS_COLUMNS: &[&str] = &[
    "update",
    "env_steps",
    "agent_steps",
    "wall_s",
    "agent_steps_per_s",
    "rollout_s",
    "update_s",
    "episodes",
    "episode_return",
    "success_rate",
    "episode_steps",
    "collisions",
    "step_reward",
    "policy_loss",
    "value_loss",
    "entropy",
    "approx_kl",
    "clip_fraction",
    "actor_grad_norm",
    "critic_grad_norm",
    "actor_lr",
    "action_std",
    "builder_s",
    "dino_loss",
    "dino_vs_uniform",
    "teacher_momentum",
    "classes_used",
    "usage_entropy",
    "agreement",
    "agreement_chance",
    "prey_speed",
    "prey_in_sight_share",
];

/// Columns of `consensus.csv` (HC-MARL runs): one row per update and layer.
pub const CONSENSUS_COLUMNS: &[&str] = &[
    "update",
    "env_steps",
    "layer",
    "classes_used",
    "usage_entropy",
    "agreement",
    "agreement_chance",
];

fn metrics_row(m: &UpdateMetrics) -> String {
    let v = [
        m.update as f64,
        m.env_steps as f64,
        m.agent_steps as f64,
        m.wall_s,
        m.agent_steps_per_s,
        m.rollout_s,
        m.update_s,
        m.episodes as f64,
        m.episode_return,
        m.success_rate,
        m.episode_steps,
        m.collisions,
        m.step_reward,
        m.policy_loss,
        m.value_loss,
        m.entropy,
        m.approx_kl,
        m.clip_fraction,
        m.actor_grad_norm,
        m.critic_grad_norm,
        m.actor_lr,
        m.action_std,
        m.builder_s,
        m.dino_loss,
        m.dino_vs_uniform,
        m.teacher_momentum,
        m.classes_used,
        m.usage_entropy,
        m.agreement,
        m.agreement_chance,
        m.prey_speed,
        m.prey_in_sight_share,
    ];
    v.iter()
        .map(|x| format!("{x}"))
        .collect::<Vec<_>>()
        .join(",")
}

/// What a finished run produced.
#[derive(Clone, Debug)]
pub struct RunSummary {
    pub dir: PathBuf,
    pub bundle_dir: PathBuf,
    /// The final evaluation without the safety filter (as trained).
    pub evaluation: EvalReport,
    /// The same episodes through each robot's safety filter (as robots run).
    pub evaluation_filtered: EvalReport,
    pub updates: usize,
    pub env_steps: u64,
    pub wall_s: f64,
}

/// Trains `config` into `dir`. With `resume`, continues the run saved there (its config must
/// describe the same networks and task; `steps` may grow). `on_update` sees every update's
/// figures (the CLI draws its progress bar from them).
pub fn train(
    config: TrainConfig,
    dir: &Path,
    resume: bool,
    device: Device,
    on_update: &mut dyn FnMut(&UpdateMetrics, &TrainConfig),
) -> Result<RunSummary, TrainError> {
    config.validate()?;
    std::fs::create_dir_all(dir).map_err(|e| io_error(dir, e))?;
    // Held until this function returns: a second process on the same run is refused.
    let _lock = lock_run(dir)?;
    let ckpt_path = dir.join(CHECKPOINT_FILE);
    let mut trainer = if ckpt_path.exists() {
        if !resume {
            return Err(TrainError::Checkpoint {
                path: dir.display().to_string(),
                message: "already holds a run; pass --resume to continue it or pick another --out"
                    .into(),
            });
        }
        let ckpt = Checkpoint::load(&ckpt_path)?;
        check_resumable(&ckpt.config, &config).map_err(|message| TrainError::Checkpoint {
            path: ckpt_path.display().to_string(),
            message,
        })?;
        let state = ckpt.into_state(&device)?;
        Trainer::from_parts(config.clone(), device, state)?
    } else {
        Trainer::new(config.clone(), device)?
    };
    let config_path = dir.join("config.toml");
    std::fs::write(&config_path, config.to_toml()).map_err(|e| io_error(&config_path, e))?;

    let done = trainer.updates_done();
    let csv_path = dir.join("metrics.csv");
    let mut csv = open_csv(&csv_path, METRICS_COLUMNS, done)?;
    let consensus_path = dir.join("consensus.csv");
    let mut consensus_csv = match trainer.consensus() {
        Some(_) => Some(open_csv(&consensus_path, CONSENSUS_COLUMNS, done)?),
        None => None,
    };
    while !trainer.finished() {
        let metrics = trainer.step()?;
        writeln!(csv, "{}", metrics_row(&metrics)).map_err(|e| io_error(&csv_path, e))?;
        if let Some(file) = consensus_csv.as_mut() {
            for (l, u) in metrics.layers.iter().enumerate() {
                writeln!(
                    file,
                    "{},{},{},{},{},{},{}",
                    metrics.update,
                    metrics.env_steps,
                    l + 1,
                    u.classes_used,
                    u.usage_entropy,
                    u.agreement,
                    u.agreement_chance
                )
                .map_err(|e| io_error(&consensus_path, e))?;
            }
        }
        on_update(&metrics, &config);
        if trainer.finished() || trainer.updates_done() % config.checkpoint_every == 0 {
            csv.flush().map_err(|e| io_error(&csv_path, e))?;
            if let Some(file) = consensus_csv.as_mut() {
                file.flush().map_err(|e| io_error(&consensus_path, e))?;
            }
            Checkpoint::of(&trainer)
                .map_err(|message| TrainError::Checkpoint {
                    path: ckpt_path.display().to_string(),
                    message,
                })?
                .save(&ckpt_path)?;
        }
    }
    drop(csv);
    drop(consensus_csv);
    let ckpt = Checkpoint::load(&ckpt_path)?;
    finish(&ckpt, dir)
}

/// The file a run locks while it trains, evaluates and exports (`DIR/train.lock`). The lock
/// is the operating system's, so it goes with the process however that ends.
pub const LOCK_FILE: &str = "train.lock";

/// Locks run `dir` for this process, or fails with [`TrainError::Busy`] when another holds it.
/// The lock lasts as long as the returned file is open.
pub fn lock_run(dir: &Path) -> Result<std::fs::File, TrainError> {
    let path = dir.join(LOCK_FILE);
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(|e| io_error(&path, e))?;
    match file.try_lock() {
        Ok(()) => Ok(file),
        Err(std::fs::TryLockError::WouldBlock) => Err(TrainError::Busy {
            path: dir.display().to_string(),
        }),
        Err(std::fs::TryLockError::Error(e)) => Err(io_error(&path, e)),
    }
}

/// Whether another process is training run `dir` now (it holds the run's lock).
pub fn is_training(dir: &Path) -> bool {
    std::fs::File::open(dir.join(LOCK_FILE))
        .is_ok_and(|f| matches!(f.try_lock(), Err(std::fs::TryLockError::WouldBlock)))
}

/// Opens a CSV for appending, keeping its rows through update `done`, or starts it with its
/// header when `done` is 0, when it is missing, or when its header is another build's (the old
/// file is kept beside it as `NAME.old`).
fn open_csv(path: &Path, columns: &[&str], done: usize) -> Result<std::fs::File, TrainError> {
    let header = columns.join(",");
    let existing = std::fs::read_to_string(path).ok();
    let same_header = existing
        .as_deref()
        .and_then(|t| t.lines().next())
        .is_some_and(|h| h == header);
    if done > 0 && existing.is_some() && !same_header {
        let old = path.with_extension("csv.old");
        std::fs::rename(path, &old).map_err(|e| io_error(path, e))?;
    }
    // A resumed run repeats the updates after its checkpoint: their rows, written before it
    // stopped, go, so each update has one row.
    let kept = match existing {
        Some(text) if done > 0 && same_header => rows_through(&text, done),
        _ => header + "\n",
    };
    std::fs::write(path, kept).map_err(|e| io_error(path, e))?;
    std::fs::OpenOptions::new()
        .append(true)
        .open(path)
        .map_err(|e| io_error(path, e))
}

/// The header and the rows of `csv` whose first column (the update) is at most `update`.
fn rows_through(csv: &str, update: usize) -> String {
    let mut lines = csv.lines();
    let mut out = lines.next().unwrap_or_default().to_owned() + "\n";
    for line in lines {
        let row_update = line.split(',').next().and_then(|u| u.parse::<usize>().ok());
        if row_update.is_some_and(|u| u <= update) {
            out += line;
            out.push('\n');
        }
    }
    out
}

/// Evaluates the checkpoint, exports its bundle and plots its curve.
fn finish(ckpt: &Checkpoint, dir: &Path) -> Result<RunSummary, TrainError> {
    let c = &ckpt.config;
    let mut policy = CheckpointPolicy::new(ckpt);
    let [evaluation, evaluation_filtered] = [false, true].map(|safety| {
        evaluate(
            &mut policy,
            &dir.display().to_string(),
            task_config(c),
            c.eval_episodes,
            c.seed.wrapping_add(1_000_003),
            safety,
        )
    });
    let (evaluation, evaluation_filtered) = (evaluation?, evaluation_filtered?);
    let both = [evaluation.clone(), evaluation_filtered.clone()];
    let eval_path = dir.join("eval.json");
    let json = serde_json::to_string_pretty(&both).expect("reports serialise");
    std::fs::write(&eval_path, json).map_err(|e| io_error(&eval_path, e))?;
    let bundle_dir = dir.join("bundle");
    if bundle_dir.exists() {
        std::fs::remove_dir_all(&bundle_dir).map_err(|e| io_error(&bundle_dir, e))?;
    }
    export_bundle(ckpt, &bundle_dir, &BundleId::default_for(ckpt), &both)?;
    let curve = Curve::from_metrics_csv(&dir.join("metrics.csv"), "episode_return")?;
    plot_learning_curves(
        &[(
            format!("{} {} N={}", c.algo.name(), c.task, c.agents),
            vec![curve],
        )],
        "episode_return",
        &dir.join("learning_curve.svg"),
    )?;
    if ckpt.consensus.is_some() {
        let label = |what: &str| format!("{what} {} N={}", c.task, c.agents);
        let agreement = Curve::from_metrics_csv(&dir.join("metrics.csv"), "agreement")?;
        let chance = Curve::from_metrics_csv(&dir.join("metrics.csv"), "agreement_chance")?;
        plot_learning_curves(
            &[
                (label("agreement"), vec![agreement]),
                (label("chance"), vec![chance]),
            ],
            "agreement",
            &dir.join("agreement_curve.svg"),
        )?;
    }
    Ok(RunSummary {
        dir: dir.to_owned(),
        bundle_dir,
        evaluation,
        evaluation_filtered,
        updates: ckpt.update,
        env_steps: ckpt.env_steps,
        wall_s: ckpt.wall_s,
    })
}

/// Whether a run saved with `saved` can continue under `new`.
fn check_resumable(saved: &TrainConfig, new: &TrainConfig) -> Result<(), String> {
    let same = saved.algo == new.algo
        && saved.task == new.task
        && saved.agents == new.agents
        && saved.hidden == new.hidden
        && saved.activation == new.activation;
    if !same {
        return Err(format!(
            "was trained as {} on {} with {} agents, hidden {:?} ({:?}); the new config differs",
            saved.algo.name(),
            saved.task,
            saved.agents,
            saved.hidden,
            saved.activation
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_resumed_run_keeps_the_rows_through_its_checkpoint() {
        let csv = "update,env_steps\n1,128\n2,256\n3,384\n";
        assert_eq!(rows_through(csv, 2), "update,env_steps\n1,128\n2,256\n");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("metrics.csv");
        std::fs::write(&path, csv).unwrap();
        let mut file = open_csv(&path, &["update", "env_steps"], 2).unwrap();
        writeln!(file, "3,384").unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), csv);
        // A fresh run starts the file over.
        drop(open_csv(&path, &["update", "env_steps"], 0).unwrap());
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            "update,env_steps\n"
        );
    }
}
