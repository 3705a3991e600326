//! The training configuration: a TOML file with documented defaults, recorded in every run.

use crate::nets::LOG_STD_MAX;
use hcswarm_bundle::onnx::Activation;
use hcswarm_core::Task;
use hcswarm_sim::TaskConfig;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Learning algorithms `hcswarm train --algo` accepts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algorithm {
    /// Multi-agent PPO: shared actor, centralised critic.
    Mappo,
    /// Hierarchical consensus MARL: MAPPO with a consensus from each robot's own history.
    Hcmarl,
    /// Heterogeneous-agent PPO: one actor per agent index, updated in a random order.
    Happo,
}

impl std::str::FromStr for Algorithm {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "mappo" => Ok(Algorithm::Mappo),
            "hcmarl" => Ok(Algorithm::Hcmarl),
            "happo" => Ok(Algorithm::Happo),
            other => Err(format!(
                "unknown algorithm {other:?} (expected mappo, hcmarl or happo)"
            )),
        }
    }
}

impl Algorithm {
    pub fn name(self) -> &'static str {
        match self {
            Algorithm::Mappo => "mappo",
            Algorithm::Hcmarl => "hcmarl",
            Algorithm::Happo => "happo",
        }
    }
}

/// Hidden activation of actor and critic.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum HiddenActivation {
    Relu,
    Tanh,
}

impl From<HiddenActivation> for Activation {
    fn from(a: HiddenActivation) -> Self {
        match a {
            HiddenActivation::Relu => Activation::Relu,
            HiddenActivation::Tanh => Activation::Tanh,
        }
    }
}

/// Everything a training run depends on. Defaults follow the MAPPO paper's continuous
/// multi-particle settings, scaled to this simulator (see docs/training.md).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Learning algorithm.
    pub algo: Algorithm,
    /// Task to train on.
    pub task: Task,
    /// Robots per team.
    pub agents: usize,
    /// Seed of the networks, the exploration noise and the environments.
    pub seed: u64,
    /// Environment steps in total (one step of one environment moves all its robots).
    pub steps: u64,
    /// Environments stepped together.
    pub envs: usize,
    /// Steps per environment between two updates (the rollout length).
    pub rollout: usize,
    /// Episode limit in control steps (0: the task's default, 1000).
    pub episode_limit: u32,
    /// Pass every action through each robot's safety filter during training, as robots
    /// run on the floor (slower; see docs/results/REPORT.md, "Trainer", for the cost).
    pub safety_in_loop: bool,
    /// Make the task's progress term exactly potential-based for `gamma`
    /// (`progress_discount = gamma`) instead of the task's default (docs/tasks.md).
    pub invariant_shaping: bool,
    /// PPO epochs over each rollout.
    pub epochs: usize,
    /// Minibatches per epoch.
    pub minibatches: usize,
    /// Discount.
    pub gamma: f32,
    /// GAE lambda.
    pub gae_lambda: f32,
    /// PPO ratio clip.
    pub clip: f32,
    /// Value clip around the rollout's prediction (normalised units); 0 turns it off.
    pub value_clip: f32,
    /// Huber loss threshold of the value loss (normalised units).
    pub huber_delta: f32,
    /// Weight of the value loss.
    pub value_coef: f32,
    /// Weight of the entropy bonus.
    pub entropy_coef: f32,
    /// Global gradient-norm clip of each network.
    pub max_grad_norm: f32,
    /// Adam learning rate of the actor.
    pub actor_lr: f64,
    /// Adam learning rate of the critic.
    pub critic_lr: f64,
    /// Adam epsilon.
    pub adam_eps: f32,
    /// Anneal both learning rates linearly to zero over the run.
    pub lr_anneal: bool,
    /// Normalise value targets with running statistics.
    pub value_norm: bool,
    /// Normalise advantages over each rollout.
    pub advantage_norm: bool,
    /// Hidden layer widths of actor and critic.
    pub hidden: Vec<usize>,
    /// Hidden activation of actor and critic.
    pub activation: HiddenActivation,
    /// Initial log standard deviation of the action noise.
    pub log_std_init: f32,
    /// Floor of the log standard deviation the policy samples with (none by default): keeps a
    /// policy exploring while its task still changes under a curriculum.
    pub log_std_min: Option<f32>,
    /// Updates between two checkpoints (the last update always writes one).
    pub checkpoint_every: usize,
    /// Deterministic evaluation episodes run after training and recorded in the bundle.
    pub eval_episodes: usize,
    /// Threads that compute each minibatch's gradients (each on a shard of the minibatch;
    /// results depend on this number, not on timing).
    pub threads: usize,
    /// HC-MARL's consensus (ignored by the other algorithms).
    pub consensus: ConsensusConfig,
    /// A training curriculum (off by default; evaluation always runs the task itself).
    pub curriculum: CurriculumConfig,
}

/// Eases a task during training and hardens it back to the task itself as the run goes on:
/// every eased parameter moves linearly from its start value to the task's own by `until` of
/// the run. Evaluation and bundles always face the task itself.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CurriculumConfig {
    /// Predator-Prey: the prey's flee speed at the start of the run, as a fraction of the
    /// robots' top speed (the task's own is 1.25). 0 (the default) leaves the speed alone.
    pub prey_speed_start: f32,
    /// Predator-Prey: the share of episodes at the start of the run whose prey starts in
    /// sight of a predator (0.25 m to 90 % of the sensing radius from the nearest one; the
    /// task's own share is 0). 0 (the default) leaves the starts alone.
    pub prey_in_sight_start: f32,
    /// Fraction of the run's updates after which the task is itself. By default 0.5.
    pub until: f64,
}

impl Default for CurriculumConfig {
    fn default() -> Self {
        Self {
            prey_speed_start: 0.0,
            prey_in_sight_start: 0.0,
            until: 0.5,
        }
    }
}

impl CurriculumConfig {
    /// Whether any parameter is eased.
    pub fn is_on(&self) -> bool {
        self.prey_speed_start > 0.0 || self.prey_in_sight_start > 0.0
    }

    /// How far the curriculum has come at `progress` (0 to 1) of the run: 0 at the start,
    /// 1 from `until` on.
    fn done(&self, progress: f64) -> f32 {
        (progress / self.until).clamp(0.0, 1.0) as f32
    }

    /// The prey's flee speed at `progress` of a run whose task sets `task_speed`, or `None`
    /// when the speed is not eased.
    pub fn prey_speed(&self, progress: f64, task_speed: f32) -> Option<f32> {
        (self.prey_speed_start > 0.0).then(|| {
            self.prey_speed_start + (task_speed - self.prey_speed_start) * self.done(progress)
        })
    }

    /// The share of in-sight prey starts at `progress`, or `None` when the starts are not
    /// eased.
    pub fn prey_in_sight_share(&self, progress: f64) -> Option<f32> {
        (self.prey_in_sight_start > 0.0)
            .then(|| self.prey_in_sight_start * (1.0 - self.done(progress)))
    }
}

/// HC-MARL's consensus builders and attention fusion (docs/training.md, "HC-MARL"). Defaults
/// are the DINO/COLA reference values where they exist.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ConsensusConfig {
    /// Classes per layer (K).
    pub classes: usize,
    /// Hierarchy layers (L); layer m reads m observations of the robot's own history.
    pub layers: usize,
    /// Steps between the observations a layer reads (s); the history is `(L - 1) s + 1` rows.
    pub stride: usize,
    /// Size of the fused consensus vector the actor reads (C).
    pub size: usize,
    /// Attention heads; must divide `size`.
    pub heads: usize,
    /// Hidden units of each layer's student and teacher MLP.
    pub hidden: usize,
    /// Student softmax temperature.
    pub student_temperature: f32,
    /// Teacher softmax temperature.
    pub teacher_temperature: f32,
    /// Momentum of the teacher's output centre.
    pub center_momentum: f32,
    /// Teacher EMA momentum at the start; it rises to 1 on a cosine schedule over the run.
    pub teacher_momentum: f32,
    /// Adam learning rate of the students (the builders' own optimiser).
    pub lr: f64,
    /// Passes of the DINO loss over each rollout's stored batch, after the PPO epochs.
    pub epochs: usize,
    /// Minibatches (student steps) per pass; the teacher's EMA schedule counts these steps.
    pub minibatches: usize,
    /// Share of each rollout's environment steps a DINO pass trains on, drawn at random
    /// anew each pass (1: all of them); less makes the builders' pass cheaper in proportion.
    pub sample_fraction: f64,
    /// Control: the students stay at their seeded random start and no DINO step runs, so a
    /// layer's class is a fixed hash of the robot's history (the network is unchanged).
    /// With `classes = 1`, the other control, the consensus is a constant.
    pub frozen_students: bool,
    /// The attention's output projection starts at zero, so `c_att` starts at 0 for every
    /// class tuple and the actor and critic begin as the constant-consensus network; the
    /// consensus enters only as the PPO loss finds it useful. On by default (chosen on the
    /// probe seeds, docs/results/training-notebook.md, "The probes on the seed that fails: the
    /// controls, the zero start, a cheaper builder pass"); off: an orthogonal start.
    pub zero_output: bool,
}

impl Default for ConsensusConfig {
    fn default() -> Self {
        Self {
            classes: 4,
            layers: 3,
            stride: 4,
            size: 16,
            heads: 2,
            hidden: 64,
            student_temperature: 0.1,
            teacher_temperature: 0.04,
            center_momentum: 0.9,
            teacher_momentum: 0.996,
            lr: 5e-4,
            epochs: 1,
            minibatches: 16,
            sample_fraction: 1.0,
            frozen_students: false,
            zero_output: true,
        }
    }
}

impl ConsensusConfig {
    /// The manifest's description of this consensus.
    pub fn spec(&self) -> hcswarm_bundle::ConsensusSpec {
        hcswarm_bundle::ConsensusSpec {
            size: self.size,
            layers: self.layers,
            classes: self.classes,
            stride: self.stride,
        }
    }

    /// Rows of history the consensus reads (`(L - 1) s + 1`).
    pub fn history(&self) -> usize {
        (self.layers - 1) * self.stride + 1
    }
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            algo: Algorithm::Mappo,
            task: Task::Rendezvous,
            agents: 3,
            seed: 1,
            steps: 2_000_000,
            envs: 64,
            rollout: 64,
            episode_limit: 0,
            safety_in_loop: false,
            invariant_shaping: false,
            epochs: 5,
            minibatches: 2,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip: 0.2,
            value_clip: 0.2,
            huber_delta: 10.0,
            value_coef: 1.0,
            entropy_coef: 0.005,
            max_grad_norm: 10.0,
            actor_lr: 7e-4,
            critic_lr: 7e-4,
            adam_eps: 1e-5,
            lr_anneal: true,
            value_norm: true,
            advantage_norm: true,
            hidden: vec![64, 64],
            activation: HiddenActivation::Relu,
            log_std_init: -0.5,
            log_std_min: None,
            checkpoint_every: 50,
            eval_episodes: 20,
            threads: 2,
            consensus: ConsensusConfig::default(),
            curriculum: CurriculumConfig::default(),
        }
    }
}

/// A configuration that cannot be trained with, and why.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("config {path}: {message}")]
    Parse { path: String, message: String },
    #[error("invalid config: {0}")]
    Invalid(String),
}

impl TrainConfig {
    /// Reads a TOML file; keys it does not set keep their defaults, unknown keys are errors.
    pub fn from_toml_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text).map_err(|e| match e {
            ConfigError::Parse { message, .. } => ConfigError::Parse {
                path: path.display().to_string(),
                message,
            },
            other => other,
        })
    }

    /// Parses TOML text and validates it.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        let config: Self = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: "<text>".into(),
            message: e.to_string().trim_end().to_owned(),
        })?;
        config.validate()?;
        Ok(config)
    }

    /// The configuration as TOML, as every run records it.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a config always serialises")
    }

    /// Checks every value; the message names the key and the accepted range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |msg: String| Err(ConfigError::Invalid(msg));
        if !(1..=32).contains(&self.agents) {
            return bad(format!("agents must be 1 to 32, got {}", self.agents));
        }
        if self.envs == 0 || self.rollout == 0 || self.epochs == 0 || self.minibatches == 0 {
            return bad("envs, rollout, epochs and minibatches must be at least 1".into());
        }
        if self.minibatches > self.envs * self.rollout {
            return bad(format!(
                "minibatches ({}) exceeds the env-steps of one rollout ({} envs x {} steps)",
                self.minibatches, self.envs, self.rollout
            ));
        }
        if self.steps < (self.envs * self.rollout) as u64 {
            return bad(format!(
                "steps ({}) must cover at least one rollout ({} envs x {} steps)",
                self.steps, self.envs, self.rollout
            ));
        }
        for (name, v) in [("gamma", self.gamma), ("gae_lambda", self.gae_lambda)] {
            if !(0.0..=1.0).contains(&v) {
                return bad(format!("{name} must be in [0, 1], got {v}"));
            }
        }
        for (name, v) in [
            ("clip", self.clip),
            ("huber_delta", self.huber_delta),
            ("max_grad_norm", self.max_grad_norm),
            ("adam_eps", self.adam_eps),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!("{name} must be a positive number, got {v}"));
            }
        }
        for (name, v) in [
            ("value_clip", self.value_clip),
            ("value_coef", self.value_coef),
            ("entropy_coef", self.entropy_coef),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(format!("{name} must be zero or positive, got {v}"));
            }
        }
        for (name, v) in [("actor_lr", self.actor_lr), ("critic_lr", self.critic_lr)] {
            if !(v.is_finite() && v > 0.0 && v < 1.0) {
                return bad(format!("{name} must be in (0, 1), got {v}"));
            }
        }
        if !self.log_std_init.is_finite() || self.log_std_init.abs() > 5.0 {
            return bad(format!(
                "log_std_init must be in [-5, 5], got {}",
                self.log_std_init
            ));
        }
        if let Some(floor) = self.log_std_min
            && !(floor.is_finite() && (-5.0..LOG_STD_MAX).contains(&floor))
        {
            return bad(format!(
                "log_std_min must be in [-5, {LOG_STD_MAX}), got {floor}"
            ));
        }
        if self.hidden.is_empty() || self.hidden.iter().any(|&h| h == 0 || h > 4096) {
            return bad(format!(
                "hidden must list 1 to 4096 units per layer, got {:?}",
                self.hidden
            ));
        }
        if self.checkpoint_every == 0 {
            return bad("checkpoint_every must be at least 1".into());
        }
        if !(1..=64).contains(&self.threads) {
            return bad(format!("threads must be 1 to 64, got {}", self.threads));
        }
        if self.algo == Algorithm::Hcmarl {
            self.consensus.validate()?;
        }
        let curriculum = &self.curriculum;
        if !(curriculum.prey_speed_start.is_finite() && curriculum.prey_speed_start >= 0.0) {
            return bad(format!(
                "curriculum.prey_speed_start must be zero (off) or positive, got {}",
                curriculum.prey_speed_start
            ));
        }
        if !(0.0..=1.0).contains(&curriculum.prey_in_sight_start) {
            return bad(format!(
                "curriculum.prey_in_sight_start must be in [0, 1], got {}",
                curriculum.prey_in_sight_start
            ));
        }
        if curriculum.is_on() && self.task != Task::PredatorPrey {
            return bad(format!(
                "the curriculum's prey keys apply to predator-prey only, not {}",
                self.task
            ));
        }
        if !(curriculum.until > 0.0 && curriculum.until <= 1.0) {
            return bad(format!(
                "curriculum.until must be in (0, 1], got {}",
                curriculum.until
            ));
        }
        Ok(())
    }

    /// Actor networks the run trains: one per agent index for HAPPO, one shared otherwise.
    pub fn actor_count(&self) -> usize {
        if self.algo == Algorithm::Happo {
            self.agents
        } else {
            1
        }
    }

    /// Size of the consensus vector the actor reads (0 without a consensus).
    pub fn consensus_size(&self) -> usize {
        if self.algo == Algorithm::Hcmarl {
            self.consensus.size
        } else {
            0
        }
    }

    /// Env-steps collected per update.
    pub fn batch_env_steps(&self) -> usize {
        self.envs * self.rollout
    }

    /// Updates the run makes.
    pub fn updates(&self) -> usize {
        (self.steps / self.batch_env_steps() as u64) as usize
    }
}

/// The simulator configuration a training config asks for.
pub fn task_config(config: &TrainConfig) -> TaskConfig {
    let mut task = TaskConfig::new(config.task, config.agents);
    if config.episode_limit > 0 {
        task.episode_limit = config.episode_limit;
    }
    if config.invariant_shaping {
        // Exactly potential-based shaping for the discount the trainer uses.
        task.progress_discount = config.gamma;
    }
    task
}

impl ConsensusConfig {
    /// Checks every value; the message names the key (`consensus.KEY`).
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |msg: String| Err(ConfigError::Invalid(msg));
        for (name, v, max) in [
            ("classes", self.classes, 256),
            ("layers", self.layers, 32),
            ("stride", self.stride, 256),
            ("size", self.size, 1024),
            ("heads", self.heads, 64),
            ("hidden", self.hidden, 4096),
            ("epochs", self.epochs, 100),
            ("minibatches", self.minibatches, 4096),
        ] {
            if !(1..=max).contains(&v) {
                return bad(format!("consensus.{name} must be 1 to {max}, got {v}"));
            }
        }
        if !self.size.is_multiple_of(self.heads) {
            return bad(format!(
                "consensus.heads ({}) must divide consensus.size ({})",
                self.heads, self.size
            ));
        }
        for (name, v) in [
            ("student_temperature", self.student_temperature),
            ("teacher_temperature", self.teacher_temperature),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(format!(
                    "consensus.{name} must be a positive number, got {v}"
                ));
            }
        }
        for (name, v) in [
            ("center_momentum", self.center_momentum),
            ("teacher_momentum", self.teacher_momentum),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(format!("consensus.{name} must be in [0, 1], got {v}"));
            }
        }
        if !(self.lr.is_finite() && self.lr > 0.0 && self.lr < 1.0) {
            return bad(format!("consensus.lr must be in (0, 1), got {}", self.lr));
        }
        if !(self.sample_fraction > 0.0 && self.sample_fraction <= 1.0) {
            return bad(format!(
                "consensus.sample_fraction must be in (0, 1], got {}",
                self.sample_fraction
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_round_trip_through_toml() {
        let c = TrainConfig::default();
        assert_eq!(TrainConfig::from_toml_str(&c.to_toml()).unwrap(), c);
    }

    #[test]
    fn keys_not_set_keep_their_defaults() {
        let c = TrainConfig::from_toml_str("task = \"navigation\"\nagents = 5\n").unwrap();
        assert_eq!((c.task, c.agents), (Task::Navigation, 5));
        assert_eq!(c.gamma, TrainConfig::default().gamma);
    }

    fn error(text: &str) -> String {
        TrainConfig::from_toml_str(text).unwrap_err().to_string()
    }

    #[test]
    fn errors_name_the_problem() {
        assert!(
            error("task = \"soccer\"").contains("soccer"),
            "{}",
            error("task = \"soccer\"")
        );
        assert!(
            error("gama = 0.9").contains("gama"),
            "{}",
            error("gama = 0.9")
        );
        assert!(error("agents = 0").contains("agents must be 1 to 32"));
        assert!(error("gamma = 1.5").contains("gamma must be in [0, 1]"));
        assert!(error("actor_lr = -1.0").contains("actor_lr"));
        assert!(error("clip = nan").contains("clip must be a positive number"));
        assert!(error("hidden = []").contains("hidden"));
        assert!(error("log_std_min = 0.5").contains("log_std_min must be in [-5, 0)"));
        assert!(error("log_std_min = -9.0").contains("log_std_min"));
        let floored = TrainConfig::from_toml_str("log_std_min = -2.3").unwrap();
        assert_eq!(floored.log_std_min, Some(-2.3));
        assert_eq!(
            TrainConfig::from_toml_str(&floored.to_toml()).unwrap(),
            floored
        );
        assert!(error("steps = 10").contains("at least one rollout"));
        let hcmarl = "algo = \"hcmarl\"\n[consensus]\n";
        assert!(error(&format!("{hcmarl}heads = 3")).contains("consensus.heads (3) must divide"));
        assert!(error(&format!("{hcmarl}classes = 0")).contains("consensus.classes"));
        assert!(error(&format!("{hcmarl}teacher_momentum = 1.5")).contains("teacher_momentum"));
        assert!(error(&format!("{hcmarl}tau = 1.0")).contains("tau"));
        for fraction in ["0.0", "1.5", "nan"] {
            let e = error(&format!("{hcmarl}sample_fraction = {fraction}"));
            assert!(
                e.contains("consensus.sample_fraction must be in (0, 1]"),
                "{e}"
            );
        }
        assert!(error("agents = \"three\"").contains("agents"));
        let pp = "task = \"predator-prey\"\n[curriculum]\n";
        assert!(error(&format!("{pp}prey_speed_start = -0.5")).contains("prey_speed_start"));
        assert!(error(&format!("{pp}prey_in_sight_start = 2")).contains("prey_in_sight_start"));
        assert!(error(&format!("{pp}until = 0")).contains("curriculum.until"));
        assert!(
            error("[curriculum]\nprey_speed_start = 0.5").contains("predator-prey only"),
            "the prey curriculum on rendezvous is refused"
        );
    }

    #[test]
    fn the_shipped_predator_prey_settings_parse_and_ease_the_task() {
        let c = TrainConfig::from_toml_str(include_str!("../configs/predator-prey.toml")).unwrap();
        assert_eq!(c.task, Task::PredatorPrey);
        assert!(c.curriculum.is_on());
        assert!(c.entropy_coef < TrainConfig::default().entropy_coef);
        assert!(c.gamma > TrainConfig::default().gamma, "a longer horizon");
        assert_eq!(c.log_std_min, Some(-2.3), "a floor on the action noise");
    }

    #[test]
    fn the_prey_curriculum_ramps_linearly_then_holds_the_task() {
        let off = CurriculumConfig::default();
        assert!(!off.is_on());
        assert_eq!(off.prey_speed(0.0, 1.25), None);
        assert_eq!(off.prey_in_sight_share(0.0), None);
        let on = CurriculumConfig {
            prey_speed_start: 0.5,
            prey_in_sight_start: 0.8,
            until: 0.6,
        };
        let speed = |p| on.prey_speed(p, 1.25).unwrap();
        let share = |p| on.prey_in_sight_share(p).unwrap();
        assert_eq!((speed(0.0), share(0.0)), (0.5, 0.8));
        assert!((speed(0.3) - 0.875).abs() < 1e-6, "{}", speed(0.3));
        assert!((share(0.3) - 0.4).abs() < 1e-6, "{}", share(0.3));
        assert_eq!((speed(0.6), share(0.6)), (1.25, 0.0));
        assert_eq!((speed(0.9), share(0.9)), (1.25, 0.0));
    }
}
