//! MAPPO (Yu et al., 2022): a shared Gaussian actor on each robot's observation, a centralised
//! critic on the global state, PPO-clip updates on GAE advantages.

use crate::config::TrainConfig;
use crate::nets::{ACTION_DIM, Actor, Critic, init_rng, to_vec};
use crate::rollout::{Rollout, StepEnd};
use crate::value_norm::ValueNorm;
use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use hcswarm_sim::{BatchedEnv, EpisodeInfo, TaskConfig};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// 0.5 ln(2 pi), the Gaussian's normalising constant per dimension.
const HALF_LN_2PI: f32 = 0.918_938_5;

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
}

/// Everything a run carries from one update to the next.
pub struct Trainer {
    config: TrainConfig,
    device: Device,
    /// Taken out only while the optimiser steps them.
    actor: Option<Actor>,
    critic: Option<Critic>,
    actor_optim: ModuleOptimizer,
    critic_optim: ModuleOptimizer,
    value_norm: ValueNorm,
    env: BatchedEnv,
    rollout: Rollout,
    update: usize,
    env_steps: u64,
    wall_offset_s: f64,
    started: Instant,
    scratch: Scratch,
}

/// Reused per-update buffers, so the hot loop does not allocate the big arrays again.
#[derive(Default)]
struct Scratch {
    noise: Vec<f32>,
    env_actions: Vec<f32>,
    order: Vec<usize>,
    mb_obs: Vec<f32>,
    mb_actions: Vec<f32>,
    mb_log_probs: Vec<f32>,
    mb_advantages: Vec<f32>,
    mb_states: Vec<f32>,
    mb_value_preds: Vec<f32>,
    mb_targets: Vec<f32>,
    advantages: Vec<f32>,
    targets: Vec<f32>,
    trunc_states: Vec<f32>,
    trunc_envs: Vec<usize>,
}

/// What [`Trainer::from_parts`] restores: networks, optimiser states and counters.
pub struct TrainerState {
    pub actor: Actor,
    pub critic: Critic,
    pub actor_optim: ModuleOptimizer,
    pub critic_optim: ModuleOptimizer,
    pub value_norm: ValueNorm,
    pub update: usize,
    pub env_steps: u64,
    pub wall_s: f64,
}

impl Trainer {
    /// A fresh run: seeded networks, optimisers and environments.
    pub fn new(config: TrainConfig, device: Device) -> Result<Self, crate::TrainError> {
        config.validate()?;
        let task = task_config(&config);
        let probe = BatchedEnv::new(task, 1, 0)?;
        let (obs_dim, state_dim) = (probe.obs_dim(), probe.state_dim());
        let mut rng = init_rng(config.seed);
        let activation = config.activation.into();
        let actor = Actor::new(
            obs_dim,
            &config.hidden,
            activation,
            config.log_std_init,
            &mut rng,
            &device,
        );
        let critic = Critic::new(state_dim, &config.hidden, activation, &mut rng, &device);
        let state = TrainerState {
            actor,
            critic,
            actor_optim: adam(&config),
            critic_optim: adam(&config),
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
        let rollout = Rollout::new(
            config.rollout,
            config.envs,
            env.n_agents(),
            env.obs_dim(),
            env.state_dim(),
        );
        Ok(Self {
            device,
            actor: Some(state.actor),
            critic: Some(state.critic),
            actor_optim: state.actor_optim,
            critic_optim: state.critic_optim,
            value_norm: state.value_norm,
            env,
            rollout,
            update: state.update,
            env_steps: state.env_steps,
            wall_offset_s: state.wall_s,
            started: Instant::now(),
            scratch: Scratch::default(),
            config,
        })
    }

    pub fn config(&self) -> &TrainConfig {
        &self.config
    }
    pub fn actor(&self) -> &Actor {
        self.actor
            .as_ref()
            .expect("the actor is back after each update")
    }
    pub fn critic(&self) -> &Critic {
        self.critic
            .as_ref()
            .expect("the critic is back after each update")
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
    /// Optimiser states, for checkpoints.
    pub fn optimisers(&self) -> (&ModuleOptimizer, &ModuleOptimizer) {
        (&self.actor_optim, &self.critic_optim)
    }
    /// Whether the configured number of steps has been reached.
    pub fn finished(&self) -> bool {
        self.update >= self.config.updates()
    }

    /// Collects one rollout and runs the PPO epochs on it.
    pub fn step(&mut self) -> Result<UpdateMetrics, crate::TrainError> {
        let start = Instant::now();
        let mut rng = ChaCha8Rng::seed_from_u64(
            self.config.seed.wrapping_add(0x5EED) ^ (self.update as u64) << 20,
        );
        let episodes = self.collect(&mut rng)?;
        let rollout_s = start.elapsed().as_secs_f64();
        let progress = self.update as f64 / self.config.updates().max(1) as f64;
        let anneal = if self.config.lr_anneal {
            1.0 - progress
        } else {
            1.0
        };
        let mut metrics = self.ppo(&mut rng, anneal);
        let update_s = start.elapsed().as_secs_f64() - rollout_s;
        self.update += 1;
        let collected = self.rollout.len() as u64;
        self.env_steps += collected;
        let n = self.env.n_agents() as u64;
        metrics.update = self.update;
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
        Ok(metrics)
    }

    /// Steps every environment `rollout` times with sampled actions, recording transitions.
    fn collect(&mut self, rng: &mut ChaCha8Rng) -> Result<Vec<EpisodeInfo>, crate::TrainError> {
        let actor = self.actor().valid();
        let critic = self.critic().valid();
        let device = actor.log_std.val().device();
        let log_std = to_vec(actor.log_std.val());
        let std: Vec<f32> = log_std.iter().map(|v| v.exp()).collect();
        let log_std_sum: f32 = log_std.iter().sum();
        let (b, n, od, sd) = (
            self.env.batch_size(),
            self.env.n_agents(),
            self.env.obs_dim(),
            self.env.state_dim(),
        );
        let rows = b * n;
        let s = &mut self.scratch;
        s.noise.resize(rows * ACTION_DIM, 0.0);
        s.env_actions.resize(rows * ACTION_DIM, 0.0);
        let mut episodes = Vec::new();
        let r = &mut self.rollout;
        for t in 0..r.steps {
            let obs = self.env.obs();
            let state = self.env.state();
            r.obs[t * rows * od..(t + 1) * rows * od].copy_from_slice(obs);
            r.states[t * b * sd..(t + 1) * b * sd].copy_from_slice(state);
            let mean = to_vec(actor.act(matrix(obs, rows, od, &device)));
            let preds = to_vec(critic.value.forward(matrix(state, b, sd, &device)));
            for (i, &p) in preds.iter().enumerate() {
                r.value_preds[t * b + i] = p;
                r.values[t * b + i] = self.value_norm.denormalize(p);
            }
            s.noise
                .iter_mut()
                .for_each(|z| *z = rng.sample(StandardNormal));
            let actions = &mut r.actions[t * rows * ACTION_DIM..(t + 1) * rows * ACTION_DIM];
            let log_probs = &mut r.log_probs[t * rows..(t + 1) * rows];
            for (row, log_prob) in log_probs.iter_mut().enumerate() {
                let mut quad = 0.0;
                for (d, sd) in std.iter().enumerate() {
                    let k = row * ACTION_DIM + d;
                    let z = s.noise[k];
                    actions[k] = mean[k] + sd * z;
                    s.env_actions[k] = actions[k].clamp(-1.0, 1.0);
                    quad += z * z;
                }
                *log_prob = -0.5 * quad - log_std_sum - HALF_LN_2PI * ACTION_DIM as f32;
            }
            self.env.step(&s.env_actions)?;
            s.trunc_envs.clear();
            s.trunc_states.clear();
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
                    s.trunc_envs.push(e);
                    s.trunc_states
                        .extend_from_slice(&self.env.final_state()[e * sd..(e + 1) * sd]);
                    StepEnd::Truncated { bootstrap: 0.0 }
                } else {
                    StepEnd::Continues
                };
                if let Some(info) = info {
                    episodes.push(*info);
                }
            }
            if !s.trunc_envs.is_empty() {
                let m = s.trunc_envs.len();
                let boot = to_vec(
                    critic
                        .value
                        .forward(matrix(&s.trunc_states, m, sd, &device)),
                );
                for (&e, &v) in s.trunc_envs.iter().zip(&boot) {
                    r.ends[t * b + e] = StepEnd::Truncated {
                        bootstrap: self.value_norm.denormalize(v),
                    };
                }
            }
        }
        let last = to_vec(
            critic
                .value
                .forward(matrix(self.env.state(), b, sd, &device)),
        );
        for (dst, &v) in r.last_values.iter_mut().zip(&last) {
            *dst = self.value_norm.denormalize(v);
        }
        r.compute_advantages(self.config.gamma, self.config.gae_lambda);
        Ok(episodes)
    }

    /// PPO epochs over the rollout; returns the loss figures (averaged over minibatches).
    fn ppo(&mut self, rng: &mut ChaCha8Rng, anneal: f64) -> UpdateMetrics {
        let c = &self.config;
        let r = &self.rollout;
        let s = &mut self.scratch;
        let (n, od, sd) = (r.agents, r.obs_dim, r.state_dim);
        let total = r.len();
        let mut actor = self.actor.take().expect("the actor is present");
        let mut critic = self.critic.take().expect("the critic is present");
        // Targets in normalised units, with the statistics including this rollout.
        self.value_norm.update(&r.returns);
        s.targets.clear();
        s.targets
            .extend(r.returns.iter().map(|&g| self.value_norm.normalize(g)));
        s.advantages.clear();
        s.advantages.extend_from_slice(&r.advantages);
        if c.advantage_norm {
            let mean = s.advantages.iter().sum::<f32>() / total as f32;
            let var = s.advantages.iter().map(|a| (a - mean).powi(2)).sum::<f32>() / total as f32;
            let std = var.sqrt() + 1e-5;
            s.advantages.iter_mut().for_each(|a| *a = (*a - mean) / std);
        }
        s.order.clear();
        s.order.extend(0..total);
        let mut sums = [0.0f64; 7];
        let mut batches = 0usize;
        let mut last_epoch = [0.0f64; 2];
        let mut last_batches = 0usize;
        for epoch in 0..c.epochs {
            s.order.shuffle(rng);
            let per = total.div_ceil(c.minibatches);
            for chunk in s.order.chunks(per) {
                let m = chunk.len();
                s.mb_obs.clear();
                s.mb_actions.clear();
                s.mb_log_probs.clear();
                s.mb_advantages.clear();
                s.mb_states.clear();
                s.mb_value_preds.clear();
                s.mb_targets.clear();
                for &i in chunk {
                    s.mb_obs
                        .extend_from_slice(&r.obs[i * n * od..(i + 1) * n * od]);
                    s.mb_actions.extend_from_slice(
                        &r.actions[i * n * ACTION_DIM..(i + 1) * n * ACTION_DIM],
                    );
                    s.mb_log_probs
                        .extend_from_slice(&r.log_probs[i * n..(i + 1) * n]);
                    s.mb_advantages
                        .extend(std::iter::repeat_n(s.advantages[i], n));
                    s.mb_states
                        .extend_from_slice(&r.states[i * sd..(i + 1) * sd]);
                    s.mb_value_preds.push(r.value_preds[i]);
                    s.mb_targets.push(s.targets[i]);
                }
                let d = &self.device;
                let rows = m * n;
                let obs = matrix(&s.mb_obs, rows, od, d);
                let actions = matrix(&s.mb_actions, rows, ACTION_DIM, d);
                let old_log_probs = matrix(&s.mb_log_probs, rows, 1, d);
                let advantages = matrix(&s.mb_advantages, rows, 1, d);
                let states = matrix(&s.mb_states, m, sd, d);
                let value_preds = matrix(&s.mb_value_preds, m, 1, d);
                let targets = matrix(&s.mb_targets, m, 1, d);

                let mean = actor.act(obs);
                let log_std = actor.log_std.val().unsqueeze::<2>();
                let z = (actions - mean) * log_std.clone().neg().exp();
                let log_probs = (z.powi_scalar(2) * -0.5 - log_std.clone()).sum_dim(1)
                    - HALF_LN_2PI * ACTION_DIM as f32;
                let log_ratio = log_probs - old_log_probs;
                let ratio = log_ratio.clone().exp();
                let surrogate = (ratio.clone() * advantages.clone())
                    .min_pair(ratio.clone().clamp(1.0 - c.clip, 1.0 + c.clip) * advantages);
                let policy_loss = surrogate.mean().neg();
                let entropy = (log_std + 0.5 + HALF_LN_2PI).sum();

                let values = critic.value.forward(states);
                let error = targets.clone() - values.clone();
                let value_loss = if c.value_clip > 0.0 {
                    let clipped = value_preds.clone()
                        + (values - value_preds).clamp(-c.value_clip, c.value_clip);
                    huber(error, c.huber_delta).max_pair(huber(targets - clipped, c.huber_delta))
                } else {
                    huber(error, c.huber_delta)
                }
                .mean();

                let loss = policy_loss.clone() - entropy.clone() * c.entropy_coef
                    + value_loss.clone() * c.value_coef;
                let mut grads = loss.backward();
                let mut actor_grads = GradientsParams::from_module(&mut grads, &actor);
                let mut critic_grads = GradientsParams::from_module(&mut grads, &critic);
                let actor_norm = clip_global_norm(&actor, &mut actor_grads, c.max_grad_norm);
                let critic_norm = clip_global_norm(&critic, &mut critic_grads, c.max_grad_norm);
                actor = self
                    .actor_optim
                    .step(c.actor_lr * anneal, actor, actor_grads);
                critic = self
                    .critic_optim
                    .step(c.critic_lr * anneal, critic, critic_grads);

                // One read back per minibatch for the logged figures.
                let kl = (ratio.clone() - 1.0 - log_ratio).mean();
                let clipped = ratio
                    .sub_scalar(1.0)
                    .abs()
                    .greater_elem(c.clip)
                    .float()
                    .mean();
                let figures = Tensor::cat(
                    vec![
                        policy_loss,
                        value_loss,
                        entropy,
                        kl,
                        clipped,
                        actor_norm,
                        critic_norm,
                    ],
                    0,
                );
                let f = to_vec(figures);
                for (sum, v) in sums.iter_mut().zip(&f) {
                    *sum += *v as f64;
                }
                batches += 1;
                if epoch + 1 == c.epochs {
                    last_epoch[0] += f[3] as f64;
                    last_epoch[1] += f[4] as f64;
                    last_batches += 1;
                }
            }
        }
        let avg = |i: usize| sums[i] / batches as f64;
        let std = to_vec(actor.log_std.val().exp());
        self.actor = Some(actor);
        self.critic = Some(critic);
        UpdateMetrics {
            policy_loss: avg(0),
            value_loss: avg(1),
            entropy: avg(2),
            approx_kl: last_epoch[0] / last_batches as f64,
            clip_fraction: last_epoch[1] / last_batches as f64,
            actor_grad_norm: avg(5),
            critic_grad_norm: avg(6),
            action_std: std.iter().map(|&v| v as f64).sum::<f64>() / std.len() as f64,
            ..Default::default()
        }
    }
}

/// Huber loss of `error` with threshold `delta`, element-wise.
fn huber(error: Tensor<2>, delta: f32) -> Tensor<2> {
    let a = error.abs();
    let q = a.clone().clamp_max(delta);
    q.clone().powi_scalar(2) * 0.5 + (a - q) * delta
}

/// Scales the gradients of `module` so their global L2 norm is at most `max_norm`; returns the
/// norm before scaling as a one-element tensor.
fn clip_global_norm<M: Module>(
    module: &M,
    grads: &mut GradientsParams,
    max_norm: f32,
) -> Tensor<1> {
    struct SquaredNorm<'a> {
        grads: &'a GradientsParams,
        sum: Option<Tensor<1>>,
    }
    impl ModuleVisitor for SquaredNorm<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.get::<D>(param.id) {
                let sq = g.powi_scalar(2).sum();
                self.sum = Some(match self.sum.take() {
                    Some(acc) => acc + sq,
                    None => sq,
                });
            }
        }
    }
    struct Scale<'a> {
        grads: &'a mut GradientsParams,
        factor: Tensor<1>,
    }
    impl ModuleVisitor for Scale<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.remove::<D>(param.id) {
                let factor = self.factor.clone().reshape([1; D]);
                self.grads.register::<D>(param.id, g * factor);
            }
        }
    }
    let mut norm = SquaredNorm { grads, sum: None };
    module.visit(&mut norm);
    let Some(sum) = norm.sum else {
        return Tensor::zeros([1], &Device::default());
    };
    let norm = sum.sqrt();
    // factor = min(1, max_norm / norm), computed on the device without a read back.
    let factor = (norm.clone().add_scalar(1e-6).recip() * max_norm).clamp_max(1.0);
    module.visit(&mut Scale { grads, factor });
    norm
}

fn matrix(values: &[f32], rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(values.to_vec(), [rows, cols]), device)
}

pub(crate) fn adam(config: &TrainConfig) -> ModuleOptimizer {
    AdamConfig::new().with_epsilon(config.adam_eps).init()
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
