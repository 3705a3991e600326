//! The update loop every algorithm shares: collect a rollout on the batched simulator with
//! the acting networks, GAE advantages, value normalisation, then the algorithm's update:
//! one shared actor for MAPPO and HC-MARL ([`crate::mappo`]; HC-MARL adds its
//! [`Consensus`]), one actor per agent index for HAPPO ([`crate::happo`]).

use crate::config::{Algorithm, TrainConfig, task_config};
use crate::hcmarl::{Consensus, LayerUsage, layer_usage};
use crate::nets::{ACTION_DIM, Actor, Critic, init_rng, to_vec};
use crate::ppo::{HALF_LN_2PI, adam, matrix};
use crate::rollout::{Rollout, StepEnd};
use crate::value_norm::ValueNorm;
use burn::module::Module;
use burn::optim::ModuleOptimizer;
use burn::tensor::Device;
use hcswarm_core::{ObservationHistory, Task};
use hcswarm_sim::{BatchedEnv, EpisodeInfo};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Figures of one update, as the metrics CSV records them.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct UpdateMetrics {
    /// Updates done, this one included.
    pub update: usize,
    /// Environment steps collected so far.
    pub env_steps: u64,
    /// Agent steps (environment steps times robots) so far.
    pub agent_steps: u64,
    /// Wall-clock seconds since the run started (resumed runs include earlier sessions).
    pub wall_s: f64,
    /// Agent steps per second over this update (rollout and PPO).
    pub agent_steps_per_s: f64,
    /// Seconds spent collecting the rollout.
    pub rollout_s: f64,
    /// Seconds spent in the PPO epochs.
    pub update_s: f64,
    /// Episodes that ended during this rollout.
    pub episodes: usize,
    /// Their mean team return (NaN when none ended).
    pub episode_return: f64,
    /// Their success rate (NaN when none ended).
    pub success_rate: f64,
    /// Their mean length in steps (NaN when none ended).
    pub episode_steps: f64,
    /// Their mean collisions (NaN when none ended).
    pub collisions: f64,
    /// Mean team reward per step of the rollout.
    pub step_reward: f64,
    pub policy_loss: f64,
    pub value_loss: f64,
    /// Entropy of the action distribution (nats).
    pub entropy: f64,
    /// Mean approximate KL divergence to the rollout policy (last epoch).
    pub approx_kl: f64,
    /// Fraction of samples whose ratio was clipped (last epoch).
    pub clip_fraction: f64,
    /// Mean gradient norm of the actor and of the critic before clipping.
    pub actor_grad_norm: f64,
    pub critic_grad_norm: f64,
    /// Learning rate of the actor this update.
    pub actor_lr: f64,
    /// Mean action standard deviation.
    pub action_std: f64,
    /// HC-MARL: seconds of the builders' DINO passes (part of `update_s`).
    pub builder_s: f64,
    /// HC-MARL: the DINO loss of the builders (NaN for the other algorithms).
    pub dino_loss: f64,
    /// The DINO loss over its value for uniform students and teachers (layers x N(N-1) x
    /// ln K): 1 while the builders have learnt nothing, falling as they agree (NaN at K = 1).
    pub dino_vs_uniform: f64,
    /// HC-MARL: the teacher's EMA momentum this update.
    pub teacher_momentum: f64,
    /// HC-MARL, means over layers: distinct classes used, entropy of class usage, the
    /// cross-robot agreement rate and the rate expected by chance (see [`LayerUsage`]).
    pub classes_used: f64,
    pub usage_entropy: f64,
    pub agreement: f64,
    pub agreement_chance: f64,
    /// HC-MARL: the same figures per layer.
    pub layers: Vec<LayerUsage>,
    /// Predator-Prey: the prey's flee speed this rollout, as a fraction of the robots' top
    /// speed (the curriculum's, or the task's own; NaN for the other tasks).
    pub prey_speed: f64,
    /// Predator-Prey: the curriculum's share of in-sight prey starts this rollout (0 without
    /// it; NaN for the other tasks).
    pub prey_in_sight_share: f64,
}

/// Everything a run carries from one update to the next.
pub struct Trainer {
    pub(crate) config: TrainConfig,
    pub(crate) device: Device,
    /// One shared actor, or one per agent index (HAPPO).
    pub(crate) actors: Vec<Actor>,
    /// Taken out only while the optimiser steps it.
    pub(crate) critic: Option<Critic>,
    /// HC-MARL's builders and attention.
    pub(crate) consensus: Option<Consensus>,
    pub(crate) actor_optims: Vec<ModuleOptimizer>,
    pub(crate) critic_optim: ModuleOptimizer,
    pub(crate) value_norm: ValueNorm,
    env: BatchedEnv,
    pub(crate) rollout: Rollout,
    /// `[B * N]` each robot's history (HC-MARL), across rollout boundaries.
    histories: Vec<ObservationHistory>,
    /// Per environment: episodes begun and steps into the current one (the history rule's
    /// episode and sequence number).
    episode_ids: Vec<u64>,
    episode_steps: Vec<u64>,
    update: usize,
    env_steps: u64,
    wall_offset_s: f64,
    started: Instant,
    noise: Vec<f32>,
    env_actions: Vec<f32>,
}

/// What [`Trainer::from_parts`] restores: networks, optimiser states and counters.
pub struct TrainerState {
    pub actors: Vec<Actor>,
    pub critic: Critic,
    pub consensus: Option<Consensus>,
    pub actor_optims: Vec<ModuleOptimizer>,
    pub critic_optim: ModuleOptimizer,
    pub value_norm: ValueNorm,
    pub update: usize,
    pub env_steps: u64,
    pub wall_s: f64,
}

/// The networks that act, without autodiff: a rollout's, or an evaluation's.
pub struct ActingNets {
    pub actors: Vec<Actor>,
    pub critic: Critic,
    /// HC-MARL: the consensus configuration, the observation size, students and attention.
    pub consensus: Option<ActingConsensus>,
}

/// HC-MARL's acting part: students (classes) and attention (`c_att`).
pub struct ActingConsensus {
    pub config: crate::config::ConsensusConfig,
    pub obs_dim: usize,
    pub students: crate::hcmarl::Students,
    /// Private: [`ActingConsensus::c_att`] keeps its results, so it must never change.
    attention: crate::hcmarl::Attention,
    /// `c_att` of each class tuple met so far: the acting attention never changes, and a
    /// rollout meets at most K^L tuples, so after its first steps no attention runs.
    c_att: std::sync::Mutex<std::collections::HashMap<Vec<u8>, Vec<f32>>>,
}

impl ActingConsensus {
    pub fn new(
        config: crate::config::ConsensusConfig,
        obs_dim: usize,
        students: crate::hcmarl::Students,
        attention: crate::hcmarl::Attention,
    ) -> Self {
        Self {
            config,
            obs_dim,
            students,
            attention,
            c_att: Default::default(),
        }
    }

    /// `c_att` `[rows, C]` of `classes` `[rows, L]`, the attention run only on tuples it has
    /// not met before.
    pub fn c_att(&self, classes: &[u8], device: &Device) -> Vec<f32> {
        let (l, c) = (self.config.layers, self.config.size);
        let mut table = self.c_att.lock().expect("no panic holds the table");
        let mut missing: Vec<u8> = Vec::new();
        for tuple in classes.chunks_exact(l) {
            if !table.contains_key(tuple) && !missing.chunks_exact(l).any(|m| m == tuple) {
                missing.extend_from_slice(tuple);
            }
        }
        if !missing.is_empty() {
            let rows = missing.len() / l;
            let one_hot = crate::hcmarl::one_hot(&missing, self.config.classes, device);
            let values = to_vec(self.attention.forward(one_hot, rows));
            for (tuple, value) in missing.chunks_exact(l).zip(values.chunks_exact(c)) {
                table.insert(tuple.to_vec(), value.to_vec());
            }
        }
        let mut out = Vec::with_capacity(classes.len() / l * c);
        for tuple in classes.chunks_exact(l) {
            out.extend_from_slice(&table[tuple]);
        }
        out
    }
}

/// What the team did at one step.
pub struct Acted {
    /// `[rows, 2]` deterministic actions (the Gaussian means).
    pub means: Vec<f32>,
    /// `[rows, C]` consensus vectors (HC-MARL; empty otherwise).
    pub consensus: Vec<f32>,
    /// `[rows, L]` classes (HC-MARL; empty otherwise).
    pub classes: Vec<u8>,
}

impl ActingNets {
    /// Acts for `rows` robots, `n` per environment (row r is agent `r % n`); `histories` is
    /// `[rows, H, obs_dim]` for HC-MARL.
    pub fn act(&self, obs: &[f32], histories: &[f32], rows: usize, n: usize) -> Acted {
        let od = obs.len() / rows;
        let device = self.critic.value.layers[0].weight.val().device();
        let (c_att, classes, cd) = match &self.consensus {
            Some(c) => {
                let classes =
                    crate::hcmarl::classes(&c.config, c.obs_dim, &c.students, histories, rows);
                (c.c_att(&classes, &device), classes, c.config.size)
            }
            None => (Vec::new(), Vec::new(), 0),
        };
        let means = if self.actors.len() == 1 {
            let input = if c_att.is_empty() {
                matrix(obs, rows, od, &device)
            } else {
                let mut input = Vec::with_capacity(rows * (od + cd));
                for (o, c) in obs.chunks_exact(od).zip(c_att.chunks_exact(cd)) {
                    input.extend_from_slice(o);
                    input.extend_from_slice(c);
                }
                matrix(&input, rows, od + cd, &device)
            };
            to_vec(self.actors[0].act(input))
        } else {
            // HAPPO: actor i acts for the robots of index i (i mod the actor count, as the
            // policy server assigns them, when the team is larger than the trained one).
            let mut means = vec![0.0; rows * ACTION_DIM];
            for (i, actor) in self.actors.iter().enumerate() {
                let pick: Vec<usize> = (0..rows)
                    .filter(|r| (r % n) % self.actors.len() == i)
                    .collect();
                if pick.is_empty() {
                    continue;
                }
                let mut x = Vec::with_capacity(pick.len() * od);
                for &r in &pick {
                    x.extend_from_slice(&obs[r * od..(r + 1) * od]);
                }
                let out = to_vec(actor.act(matrix(&x, pick.len(), od, &device)));
                for (j, &r) in pick.iter().enumerate() {
                    means[r * ACTION_DIM..(r + 1) * ACTION_DIM]
                        .copy_from_slice(&out[j * ACTION_DIM..(j + 1) * ACTION_DIM]);
                }
            }
            means
        };
        Acted {
            means,
            consensus: c_att,
            classes,
        }
        .checked(rows, cd)
    }

    /// The critic's values (normalised units) of `states` `[envs, state_dim]`, with the team's
    /// mean consensus `[envs * n, C]` appended for HC-MARL.
    pub fn values(&self, states: &[f32], envs: usize, consensus: &[f32], n: usize) -> Vec<f32> {
        let device = self.critic.value.layers[0].weight.val().device();
        let input = critic_input(states, envs, consensus, n);
        let cols = input.len() / envs.max(1);
        to_vec(
            self.critic
                .value
                .forward(matrix(&input, envs, cols, &device)),
        )
    }
}

impl Acted {
    fn checked(self, rows: usize, c: usize) -> Self {
        debug_assert_eq!(self.means.len(), rows * ACTION_DIM);
        debug_assert_eq!(self.consensus.len(), rows * c);
        self
    }
}

/// `[envs, state_dim + C]`: each environment's state followed by its robots' mean consensus
/// (HC-MARL's critic input; the state alone when `consensus` is empty).
pub fn critic_input(states: &[f32], envs: usize, consensus: &[f32], n: usize) -> Vec<f32> {
    if consensus.is_empty() {
        return states.to_vec();
    }
    let sd = states.len() / envs;
    let c = consensus.len() / (envs * n);
    let mut out = Vec::with_capacity(envs * (sd + c));
    for e in 0..envs {
        out.extend_from_slice(&states[e * sd..(e + 1) * sd]);
        let start = out.len();
        out.resize(start + c, 0.0);
        for i in 0..n {
            let row = &consensus[(e * n + i) * c..(e * n + i + 1) * c];
            out[start..]
                .iter_mut()
                .zip(row)
                .for_each(|(o, v)| *o += v / n as f32);
        }
    }
    out
}

impl Trainer {
    /// A fresh run: seeded networks, optimisers and environments.
    pub fn new(config: TrainConfig, device: Device) -> Result<Self, crate::TrainError> {
        config.validate()?;
        let task = task_config(&config);
        let probe = BatchedEnv::new(task, 1, 0)?;
        let (obs_dim, state_dim) = (probe.obs_dim(), probe.state_dim());
        let c = config.consensus_size();
        let mut rng = init_rng(config.seed);
        let activation = config.activation.into();
        let mut actors = vec![Actor::new(
            obs_dim + c,
            &config.hidden,
            activation,
            config.log_std_init,
            0,
            &mut rng,
            &device,
        )];
        let critic = Critic::new(state_dim + c, &config.hidden, activation, &mut rng, &device);
        for i in 1..config.actor_count() {
            actors.push(Actor::new(
                obs_dim,
                &config.hidden,
                activation,
                config.log_std_init,
                i,
                &mut rng,
                &device,
            ));
        }
        let consensus = (config.algo == Algorithm::Hcmarl)
            .then(|| Consensus::new(&config.consensus, obs_dim, &mut rng, &device));
        let state = TrainerState {
            actor_optims: actors.iter().map(|_| adam(config.adam_eps)).collect(),
            actors,
            critic,
            consensus,
            critic_optim: adam(config.adam_eps),
            value_norm: ValueNorm::new(config.value_norm),
            update: 0,
            env_steps: 0,
            wall_s: 0.0,
        };
        Self::from_parts(config, device, state)
    }

    /// A run continuing from `state` (a checkpoint). Environments start new episodes seeded by
    /// the seed and the update count.
    pub fn from_parts(
        config: TrainConfig,
        device: Device,
        state: TrainerState,
    ) -> Result<Self, crate::TrainError> {
        config.validate()?;
        let env_seed = config.seed ^ (state.update as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        let task = task_config(&config);
        let mut env = BatchedEnv::new(task.clone(), config.envs, env_seed)?;
        if config.safety_in_loop {
            env = env.with_safety(hcswarm_sim::safety_config(&task));
        }
        let consensus_shape = state
            .consensus
            .as_ref()
            .map(|c| (c.history(), c.config.layers));
        let rollout = Rollout::new(
            config.rollout,
            config.envs,
            env.n_agents(),
            env.obs_dim(),
            env.state_dim(),
            consensus_shape,
        );
        let robots = config.envs * env.n_agents();
        Ok(Self {
            device,
            actors: state.actors,
            critic: Some(state.critic),
            consensus: state.consensus,
            actor_optims: state.actor_optims,
            critic_optim: state.critic_optim,
            value_norm: state.value_norm,
            env,
            rollout,
            histories: vec![ObservationHistory::new(); robots],
            episode_ids: vec![0; config.envs],
            episode_steps: vec![0; config.envs],
            update: state.update,
            env_steps: state.env_steps,
            wall_offset_s: state.wall_s,
            started: Instant::now(),
            noise: Vec::new(),
            env_actions: Vec::new(),
            config,
        })
    }

    pub fn config(&self) -> &TrainConfig {
        &self.config
    }
    /// The actors: one shared, or one per agent index (HAPPO).
    pub fn actors(&self) -> &[Actor] {
        &self.actors
    }
    /// The first (for MAPPO and HC-MARL, the only) actor.
    pub fn actor(&self) -> &Actor {
        &self.actors[0]
    }
    pub fn critic(&self) -> &Critic {
        self.critic
            .as_ref()
            .expect("the critic is back after each update")
    }
    /// HC-MARL's consensus.
    pub fn consensus(&self) -> Option<&Consensus> {
        self.consensus.as_ref()
    }
    pub fn value_norm(&self) -> &ValueNorm {
        &self.value_norm
    }
    pub fn updates_done(&self) -> usize {
        self.update
    }
    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }
    /// Wall-clock seconds of the run, earlier sessions included.
    pub fn wall_s(&self) -> f64 {
        self.wall_offset_s + self.started.elapsed().as_secs_f64()
    }
    /// Optimiser states of the actors and of the critic, for checkpoints.
    pub fn optimisers(&self) -> (&[ModuleOptimizer], &ModuleOptimizer) {
        (&self.actor_optims, &self.critic_optim)
    }
    /// Whether the configured number of steps has been reached.
    pub fn finished(&self) -> bool {
        self.update >= self.config.updates()
    }

    /// The networks as they act now, without autodiff.
    pub fn acting(&self) -> ActingNets {
        ActingNets {
            actors: self.actors.iter().map(|a| a.valid()).collect(),
            critic: self.critic().valid(),
            consensus: self.consensus.as_ref().map(|c| {
                ActingConsensus::new(
                    c.config.clone(),
                    c.obs_dim,
                    c.students().valid(),
                    c.attention().valid(),
                )
            }),
        }
    }

    /// Collects one rollout and runs the algorithm's update on it.
    pub fn step(&mut self) -> Result<UpdateMetrics, crate::TrainError> {
        let start = Instant::now();
        let mut rng = ChaCha8Rng::seed_from_u64(
            self.config.seed.wrapping_add(0x5EED) ^ (self.update as u64) << 20,
        );
        let progress = self.update as f64 / self.config.updates().max(1) as f64;
        let task_speed = task_config(&self.config).prey_speed_fraction;
        let curriculum = &self.config.curriculum;
        if let Some(speed) = curriculum.prey_speed(progress, task_speed) {
            self.env.set_prey_speed_fraction(speed)?;
        }
        let share = curriculum.prey_in_sight_share(progress);
        if let Some(share) = share {
            self.env.set_prey_in_sight_share(share)?;
        }
        let (prey_speed, prey_in_sight_share) = if self.config.task == Task::PredatorPrey {
            (
                f64::from(self.env.config().prey_speed_fraction),
                f64::from(share.unwrap_or(0.0)),
            )
        } else {
            (f64::NAN, f64::NAN)
        };
        let episodes = self.collect(&mut rng)?;
        let rollout_s = start.elapsed().as_secs_f64();
        let anneal = if self.config.lr_anneal {
            1.0 - progress
        } else {
            1.0
        };
        let mut metrics = match self.config.algo {
            Algorithm::Happo => crate::happo::update(self, &mut rng, anneal),
            Algorithm::Mappo | Algorithm::Hcmarl => crate::mappo::update(self, &mut rng, anneal),
        };
        metrics.dino_loss = f64::NAN;
        metrics.dino_vs_uniform = f64::NAN;
        metrics.teacher_momentum = f64::NAN;
        metrics.classes_used = f64::NAN;
        metrics.usage_entropy = f64::NAN;
        metrics.agreement = f64::NAN;
        metrics.agreement_chance = f64::NAN;
        if let Some(consensus) = self.consensus.as_mut() {
            let builder_start = Instant::now();
            let r = &self.rollout;
            let samples = r.len();
            let usage = layer_usage(
                &r.classes,
                samples,
                r.agents,
                r.layers,
                consensus.config.classes,
            );
            let progress_end = (self.update + 1) as f64 / self.config.updates().max(1) as f64;
            let dino = consensus.train_builders(
                r,
                progress,
                progress_end.min(1.0),
                self.config.threads,
                &mut rng,
                &self.device,
            );
            let mean = |f: &dyn Fn(&LayerUsage) -> f64| {
                usage.iter().map(f).sum::<f64>() / usage.len() as f64
            };
            metrics.builder_s = builder_start.elapsed().as_secs_f64();
            metrics.dino_loss = dino.loss;
            let (k, n) = (consensus.config.classes as f64, r.agents as f64);
            let uniform = consensus.config.layers as f64 * n * (n - 1.0) * k.ln();
            metrics.dino_vs_uniform = if uniform > 0.0 {
                dino.loss / uniform
            } else {
                f64::NAN
            };
            metrics.teacher_momentum = dino.teacher_momentum;
            metrics.classes_used = mean(&|u| u.classes_used as f64);
            metrics.usage_entropy = mean(&|u| u.usage_entropy);
            metrics.agreement = mean(&|u| u.agreement);
            metrics.agreement_chance = mean(&|u| u.agreement_chance);
            metrics.layers = usage;
        }
        let update_s = start.elapsed().as_secs_f64() - rollout_s;
        self.update += 1;
        let collected = self.rollout.len() as u64;
        self.env_steps += collected;
        let n = self.env.n_agents() as u64;
        metrics.update = self.update;
        metrics.prey_speed = prey_speed;
        metrics.prey_in_sight_share = prey_in_sight_share;
        metrics.env_steps = self.env_steps;
        metrics.agent_steps = self.env_steps * n;
        metrics.wall_s = self.wall_s();
        metrics.rollout_s = rollout_s;
        metrics.update_s = update_s;
        metrics.agent_steps_per_s = (collected * n) as f64 / (rollout_s + update_s);
        metrics.actor_lr = self.config.actor_lr * anneal;
        metrics.episodes = episodes.len();
        let mean = |f: &dyn Fn(&EpisodeInfo) -> f64| {
            if episodes.is_empty() {
                f64::NAN
            } else {
                episodes.iter().map(f).sum::<f64>() / episodes.len() as f64
            }
        };
        metrics.episode_return = mean(&|e| e.episode_return as f64);
        metrics.success_rate = mean(&|e| e.success as u8 as f64);
        metrics.episode_steps = mean(&|e| e.steps as f64);
        metrics.collisions = mean(&|e| e.collisions as f64);
        metrics.step_reward =
            self.rollout.rewards.iter().map(|&r| r as f64).sum::<f64>() / collected as f64;
        let stds: Vec<f64> = self
            .actors
            .iter()
            .flat_map(|a| to_vec(a.effective_log_std(self.config.log_std_min).exp()))
            .map(f64::from)
            .collect();
        metrics.action_std = stds.iter().sum::<f64>() / stds.len() as f64;
        Ok(metrics)
    }

    /// Steps every environment `rollout` times with sampled actions, recording transitions.
    fn collect(&mut self, rng: &mut ChaCha8Rng) -> Result<Vec<EpisodeInfo>, crate::TrainError> {
        let nets = self.acting();
        let stds: Vec<Vec<f32>> = nets
            .actors
            .iter()
            .map(|a| to_vec(a.effective_log_std(self.config.log_std_min)))
            .collect();
        let (b, n, od, sd) = (
            self.env.batch_size(),
            self.env.n_agents(),
            self.env.obs_dim(),
            self.env.state_dim(),
        );
        let rows = b * n;
        self.noise.resize(rows * ACTION_DIM, 0.0);
        self.env_actions.resize(rows * ACTION_DIM, 0.0);
        let mut episodes = Vec::new();
        let mut trunc_envs = Vec::new();
        let mut trunc_states = Vec::new();
        let mut trunc_consensus = Vec::new();
        let mut team_consensus = Vec::new();
        let r = &mut self.rollout;
        let (h, l) = (r.history, r.layers);
        for t in 0..r.steps {
            let obs = self.env.obs();
            let state = self.env.state();
            r.obs[t * rows * od..(t + 1) * rows * od].copy_from_slice(obs);
            r.states[t * b * sd..(t + 1) * b * sd].copy_from_slice(state);
            let hist = &mut r.histories[t * rows * h * od..(t + 1) * rows * h * od];
            if h > 0 {
                let mut flat = Vec::with_capacity(h * od);
                for (robot, history) in self.histories.iter_mut().enumerate() {
                    let e = robot / n;
                    history.push(
                        self.episode_ids[e],
                        self.episode_steps[e],
                        &obs[robot * od..(robot + 1) * od],
                        h,
                    );
                    flat.clear();
                    history.extend_into(&mut flat);
                    hist[robot * h * od..(robot + 1) * h * od].copy_from_slice(&flat);
                }
            }
            let acted = nets.act(obs, hist, rows, n);
            r.classes[t * rows * l..(t + 1) * rows * l].copy_from_slice(&acted.classes);
            let preds = nets.values(state, b, &acted.consensus, n);
            for (i, &p) in preds.iter().enumerate() {
                r.value_preds[t * b + i] = p;
                r.values[t * b + i] = self.value_norm.denormalize(p);
            }
            self.noise
                .iter_mut()
                .for_each(|z| *z = rng.sample(StandardNormal));
            let actions = &mut r.actions[t * rows * ACTION_DIM..(t + 1) * rows * ACTION_DIM];
            let log_probs = &mut r.log_probs[t * rows..(t + 1) * rows];
            for (row, log_prob) in log_probs.iter_mut().enumerate() {
                let log_std = &stds[(row % n) % stds.len()];
                let mut quad = 0.0;
                for (d, ls) in log_std.iter().enumerate() {
                    let k = row * ACTION_DIM + d;
                    let z = self.noise[k];
                    actions[k] = acted.means[k] + ls.exp() * z;
                    self.env_actions[k] = actions[k].clamp(-1.0, 1.0);
                    quad += z * z;
                }
                *log_prob =
                    -0.5 * quad - log_std.iter().sum::<f32>() - HALF_LN_2PI * ACTION_DIM as f32;
            }
            self.env.step(&self.env_actions)?;
            trunc_envs.clear();
            trunc_states.clear();
            trunc_consensus.clear();
            let c = acted.consensus.len() / rows;
            for (e, (outcome, info)) in self
                .env
                .outcomes()
                .iter()
                .zip(self.env.episode_infos())
                .enumerate()
            {
                let i = t * b + e;
                r.rewards[i] = outcome.reward;
                r.ends[i] = if outcome.terminated {
                    StepEnd::Terminated
                } else if outcome.truncated {
                    trunc_envs.push(e);
                    trunc_states.extend_from_slice(&self.env.final_state()[e * sd..(e + 1) * sd]);
                    trunc_consensus.extend_from_slice(&acted.consensus[e * n * c..(e + 1) * n * c]);
                    StepEnd::Truncated { bootstrap: 0.0 }
                } else {
                    StepEnd::Continues
                };
                if outcome.terminated || outcome.truncated {
                    self.episode_ids[e] += 1;
                    self.episode_steps[e] = 0;
                } else {
                    self.episode_steps[e] += 1;
                }
                if let Some(info) = info {
                    episodes.push(*info);
                }
            }
            if !trunc_envs.is_empty() {
                // The final state's value with the consensus the team held at that step.
                let boot = nets.values(&trunc_states, trunc_envs.len(), &trunc_consensus, n);
                for (&e, &v) in trunc_envs.iter().zip(&boot) {
                    r.ends[t * b + e] = StepEnd::Truncated {
                        bootstrap: self.value_norm.denormalize(v),
                    };
                }
            }
            team_consensus = acted.consensus;
        }
        // The next state's value, with the consensus of the rollout's last step (the next
        // rollout pushes the next observation into the histories).
        let last = nets.values(self.env.state(), b, &team_consensus, n);
        for (dst, &v) in r.last_values.iter_mut().zip(&last) {
            *dst = self.value_norm.denormalize(v);
        }
        r.compute_advantages(self.config.gamma, self.config.gae_lambda);
        Ok(episodes)
    }

    /// Updates the value normaliser with the rollout's returns; returns the advantages
    /// (normalised when configured) and the value targets in normalised units.
    pub(crate) fn advantages_and_targets(&mut self) -> (Vec<f32>, Vec<f32>) {
        let r = &self.rollout;
        self.value_norm.update(&r.returns);
        let targets = r
            .returns
            .iter()
            .map(|&g| self.value_norm.normalize(g))
            .collect();
        let mut advantages = r.advantages.clone();
        if self.config.advantage_norm {
            let total = advantages.len() as f32;
            let mean = advantages.iter().sum::<f32>() / total;
            let var = advantages.iter().map(|a| (a - mean).powi(2)).sum::<f32>() / total;
            let std = var.sqrt() + 1e-5;
            advantages.iter_mut().for_each(|a| *a = (*a - mean) / std);
        }
        (advantages, targets)
    }
}
