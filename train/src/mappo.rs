//! MAPPO's update (Yu et al., 2022): PPO-clip epochs of one shared actor on every robot's
//! observation and of the centralised critic on the global state, one joint loss per
//! minibatch. HC-MARL is this update with the consensus: the actor reads `[o_i, c_att_i]`, the
//! critic `[state, mean_i c_att_i]`, and the PPO loss also trains the attention that makes
//! `c_att` from the classes stored in the rollout.

use crate::nets::{ACTION_DIM, to_vec};
use crate::ppo::{
    add_grads, clip_global_norm, entropy, graph_copy, kl_and_clip_fraction, log_prob, matrix,
    shard_count, sharded, surrogate, value_loss,
};
use crate::trainer::{Trainer, UpdateMetrics};
use burn::optim::GradientsParams;
use burn::tensor::Tensor;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

/// Figures of a minibatch, in this order: policy loss, value loss, entropy, approximate KL,
/// clipped fraction.
const FIGURES: usize = 5;

/// The PPO epochs of a shared actor over the trainer's rollout.
pub(crate) fn update(trainer: &mut Trainer, rng: &mut ChaCha8Rng, anneal: f64) -> UpdateMetrics {
    let (advantages, targets) = trainer.advantages_and_targets();
    let c = trainer.config.clone();
    let threads = trainer.config.threads;
    let total = trainer.rollout.len();
    let mut order: Vec<usize> = (0..total).collect();
    let mut sums = [0.0f64; FIGURES + 2];
    let mut batches = 0usize;
    let mut last_epoch = [0.0f64; 2];
    let mut last_batches = 0usize;
    for epoch in 0..c.epochs {
        order.shuffle(rng);
        for chunk in order.chunks(total.div_ceil(c.minibatches)) {
            let ctx = LossContext {
                config: &c,
                rollout: &trainer.rollout,
                device: &trainer.device,
                consensus: trainer
                    .consensus
                    .as_ref()
                    .map(|k| (k.config.classes, k.config.size)),
            };
            let actor = &trainer.actors[0];
            let critic = trainer.critic();
            let attention = trainer.consensus.as_ref().map(|k| k.attention());
            let shards = shard_count(chunk.len(), trainer.rollout.agents, threads);
            let results = sharded(chunk.len(), shards, threads, |range| {
                let idx = &chunk[range];
                let weight = idx.len() as f32 / chunk.len() as f32;
                let actor = graph_copy(actor);
                let critic = graph_copy(critic);
                let attention = attention.map(graph_copy);
                let batch = Minibatch::gather(ctx.rollout, idx, &advantages, &targets);
                let (loss, figures) = batch.loss(&ctx, &actor, &critic, attention.as_ref());
                let mut grads = (loss * weight).backward();
                let actor_grads = GradientsParams::from_module(&mut grads, &actor);
                let critic_grads = GradientsParams::from_module(&mut grads, &critic);
                let attention_grads = attention
                    .as_ref()
                    .map(|a| GradientsParams::from_module(&mut grads, a));
                let figures: Vec<f32> = to_vec(figures).into_iter().map(|v| v * weight).collect();
                (actor_grads, critic_grads, attention_grads, figures)
            });
            let mut figures = [0.0f32; FIGURES];
            let mut actor_grads = GradientsParams::new();
            let mut critic_grads = GradientsParams::new();
            let mut attention_grads = GradientsParams::new();
            for (a, cr, att, f) in results {
                add_grads(actor, &mut actor_grads, a);
                add_grads(critic, &mut critic_grads, cr);
                if let (Some(module), Some(g)) = (attention, att) {
                    add_grads(module, &mut attention_grads, g);
                }
                figures
                    .iter_mut()
                    .zip(f)
                    .for_each(|(s, v): (&mut f32, f32)| *s += v);
            }
            let actor_norm = clip_global_norm(actor, &mut actor_grads, c.max_grad_norm);
            let critic_norm = clip_global_norm(critic, &mut critic_grads, c.max_grad_norm);
            if let Some(module) = attention {
                clip_global_norm(module, &mut attention_grads, c.max_grad_norm);
            }
            let norms = to_vec(Tensor::cat(vec![actor_norm, critic_norm], 0));
            let actor = trainer.actors.remove(0);
            let actor = trainer.actor_optims[0].step(c.actor_lr * anneal, actor, actor_grads);
            trainer.actors.insert(0, actor);
            let critic = trainer.critic.take().expect("the critic is present");
            trainer.critic = Some(trainer.critic_optim.step(
                c.critic_lr * anneal,
                critic,
                critic_grads,
            ));
            if let Some(consensus) = trainer.consensus.as_mut() {
                consensus.step_attention(c.actor_lr * anneal, attention_grads);
            }
            for (sum, v) in sums.iter_mut().zip(figures.iter().chain(&norms)) {
                *sum += *v as f64;
            }
            batches += 1;
            if epoch + 1 == c.epochs {
                last_epoch[0] += figures[3] as f64;
                last_epoch[1] += figures[4] as f64;
                last_batches += 1;
            }
        }
    }
    let avg = |i: usize| sums[i] / batches as f64;
    UpdateMetrics {
        policy_loss: avg(0),
        value_loss: avg(1),
        entropy: avg(2),
        approx_kl: last_epoch[0] / last_batches as f64,
        clip_fraction: last_epoch[1] / last_batches as f64,
        actor_grad_norm: avg(5),
        critic_grad_norm: avg(6),
        ..Default::default()
    }
}

/// What a gradient shard reads besides the networks.
pub(crate) struct LossContext<'a> {
    pub config: &'a crate::config::TrainConfig,
    pub rollout: &'a crate::rollout::Rollout,
    pub device: &'a burn::tensor::Device,
    /// HC-MARL's classes per layer (K) and consensus size (C).
    pub consensus: Option<(usize, usize)>,
}

/// The host data of a minibatch: env-steps `idx` of the rollout with all their robots.
struct Minibatch {
    env_steps: usize,
    obs: Vec<f32>,
    classes: Vec<u8>,
    actions: Vec<f32>,
    log_probs: Vec<f32>,
    advantages: Vec<f32>,
    states: Vec<f32>,
    value_preds: Vec<f32>,
    targets: Vec<f32>,
}

impl Minibatch {
    fn gather(
        r: &crate::rollout::Rollout,
        idx: &[usize],
        advantages: &[f32],
        targets: &[f32],
    ) -> Self {
        let (n, od, sd, l) = (r.agents, r.obs_dim, r.state_dim, r.layers);
        let m = idx.len();
        let mut b = Self {
            env_steps: m,
            obs: Vec::with_capacity(m * n * od),
            classes: Vec::with_capacity(m * n * l),
            actions: Vec::with_capacity(m * n * ACTION_DIM),
            log_probs: Vec::with_capacity(m * n),
            advantages: Vec::with_capacity(m * n),
            states: Vec::with_capacity(m * sd),
            value_preds: Vec::with_capacity(m),
            targets: Vec::with_capacity(m),
        };
        for &i in idx {
            b.obs
                .extend_from_slice(&r.obs[i * n * od..(i + 1) * n * od]);
            b.classes
                .extend_from_slice(&r.classes[i * n * l..(i + 1) * n * l]);
            b.actions
                .extend_from_slice(&r.actions[i * n * ACTION_DIM..(i + 1) * n * ACTION_DIM]);
            b.log_probs
                .extend_from_slice(&r.log_probs[i * n..(i + 1) * n]);
            b.advantages.extend(std::iter::repeat_n(advantages[i], n));
            b.states.extend_from_slice(&r.states[i * sd..(i + 1) * sd]);
            b.value_preds.push(r.value_preds[i]);
            b.targets.push(targets[i]);
        }
        b
    }

    /// The joint loss (policy - entropy bonus + value) and the figures `[FIGURES]`.
    fn loss(
        &self,
        t: &LossContext<'_>,
        actor: &crate::nets::Actor,
        critic: &crate::nets::Critic,
        attention: Option<&crate::hcmarl::Attention>,
    ) -> (Tensor<1>, Tensor<1>) {
        let c = t.config;
        let r = t.rollout;
        let d = t.device;
        let (m, n) = (self.env_steps, r.agents);
        let rows = m * n;
        let obs = matrix(&self.obs, rows, r.obs_dim, d);
        let states = matrix(&self.states, m, r.state_dim, d);
        let (actor_in, critic_in) = match (attention, t.consensus) {
            (Some(attention), Some((classes, size))) => {
                let c_att = attention.forward_classes(&self.classes, classes, d);
                let team = c_att
                    .clone()
                    .reshape([m, n, size])
                    .mean_dim(1)
                    .reshape([m, size]);
                (
                    Tensor::cat(vec![obs, c_att], 1),
                    Tensor::cat(vec![states, team], 1),
                )
            }
            _ => (obs, states),
        };
        let mean = actor.act(actor_in);
        let log_probs = log_prob(
            actor,
            c.log_std_min,
            mean,
            matrix(&self.actions, rows, ACTION_DIM, d),
        );
        let (surrogate, ratio, log_ratio) = surrogate(
            log_probs,
            matrix(&self.log_probs, rows, 1, d),
            matrix(&self.advantages, rows, 1, d),
            c.clip,
        );
        let policy_loss = surrogate.mean().neg();
        let entropy = entropy(actor, c.log_std_min);
        let value_loss = value_loss(
            critic.value.forward(critic_in),
            matrix(&self.value_preds, m, 1, d),
            matrix(&self.targets, m, 1, d),
            c.value_clip,
            c.huber_delta,
        );
        let loss = policy_loss.clone() - entropy.clone() * c.entropy_coef
            + value_loss.clone() * c.value_coef;
        let (kl, clipped) = kl_and_clip_fraction(ratio, log_ratio, c.clip);
        let figures = Tensor::cat(vec![policy_loss, value_loss, entropy, kl, clipped], 0);
        (loss, figures.detach())
    }
}
