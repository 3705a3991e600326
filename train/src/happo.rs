//! HAPPO's update (Kuba et al., 2022, as in HARL): no parameter sharing. The critic trains on
//! the value loss alone, as in MAPPO; then the actors, one per agent index, update one after
//! another in a random order each update, agent i's surrogate weighted by the product of the
//! probability ratios (new over rollout policy) of the agents updated before it, and that
//! factor then multiplied by agent i's own new ratios.

use crate::nets::{ACTION_DIM, to_vec};
use crate::ppo::{
    add_grads, clip_global_norm, entropy, graph_copy, kl_and_clip_fraction, log_prob, matrix,
    shard_count, sharded, surrogate, value_loss,
};
use crate::trainer::{Trainer, UpdateMetrics};
use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::Tensor;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

pub(crate) fn update(trainer: &mut Trainer, rng: &mut ChaCha8Rng, anneal: f64) -> UpdateMetrics {
    let (advantages, targets) = trainer.advantages_and_targets();
    let c = trainer.config.clone();
    let threads = trainer.config.threads;
    let total = trainer.rollout.len();
    let per = total.div_ceil(c.minibatches);
    let n = trainer.rollout.agents;
    let mut order: Vec<usize> = (0..total).collect();

    // The critic: value-loss epochs.
    let (mut value_sum, mut critic_norm_sum, mut critic_batches) = (0.0f64, 0.0f64, 0usize);
    for _ in 0..c.epochs {
        order.shuffle(rng);
        for chunk in order.chunks(per) {
            let (r, d) = (&trainer.rollout, &trainer.device);
            let critic = trainer.critic();
            let shards = shard_count(chunk.len(), 1, threads);
            let results = sharded(chunk.len(), shards, threads, |range| {
                let idx = &chunk[range];
                let weight = idx.len() as f32 / chunk.len() as f32;
                let critic = graph_copy(critic);
                let sd = r.state_dim;
                let mut states = Vec::with_capacity(idx.len() * sd);
                for &i in idx {
                    states.extend_from_slice(&r.states[i * sd..(i + 1) * sd]);
                }
                let pick = |v: &[f32]| idx.iter().map(|&i| v[i]).collect::<Vec<f32>>();
                let m = idx.len();
                let loss = value_loss(
                    critic.value.forward(matrix(&states, m, sd, d)),
                    matrix(&pick(&r.value_preds), m, 1, d),
                    matrix(&pick(&targets), m, 1, d),
                    c.value_clip,
                    c.huber_delta,
                );
                let figure = to_vec(loss.clone().detach())[0] * weight;
                let mut grads = (loss * (c.value_coef * weight)).backward();
                (GradientsParams::from_module(&mut grads, &critic), figure)
            });
            let mut grads = GradientsParams::new();
            for (g, f) in results {
                add_grads(critic, &mut grads, g);
                value_sum += f as f64;
            }
            let norm = clip_global_norm(critic, &mut grads, c.max_grad_norm);
            critic_norm_sum += to_vec(norm)[0] as f64;
            critic_batches += 1;
            let critic = trainer.critic.take().expect("the critic is present");
            trainer.critic = Some(
                trainer
                    .critic_optim
                    .step(c.critic_lr * anneal, critic, grads),
            );
        }
    }

    // The actors, in a random order.
    let mut factor = vec![1.0f32; total];
    let mut agents: Vec<usize> = (0..n).collect();
    agents.shuffle(rng);
    let mut sums = [0.0f64; 3];
    let (mut batches, mut last) = (0usize, [0.0f64; 2]);
    let mut last_batches = 0usize;
    for &agent in &agents {
        for epoch in 0..c.epochs {
            order.shuffle(rng);
            for chunk in order.chunks(per) {
                let (r, d) = (&trainer.rollout, &trainer.device);
                let actor = &trainer.actors[agent];
                let shards = shard_count(chunk.len(), 1, threads);
                let results = sharded(chunk.len(), shards, threads, |range| {
                    let idx = &chunk[range];
                    let weight = idx.len() as f32 / chunk.len() as f32;
                    let actor = graph_copy(actor);
                    let m = idx.len();
                    let (obs, actions, old) = agent_rows(r, idx, agent);
                    let adv: Vec<f32> = idx.iter().map(|&i| advantages[i]).collect();
                    let factors: Vec<f32> = idx.iter().map(|&i| factor[i]).collect();
                    let mean = actor.act(matrix(&obs, m, r.obs_dim, d));
                    let lp = log_prob(
                        &actor,
                        c.log_std_min,
                        mean,
                        matrix(&actions, m, ACTION_DIM, d),
                    );
                    let (surr, ratio, log_ratio) =
                        surrogate(lp, matrix(&old, m, 1, d), matrix(&adv, m, 1, d), c.clip);
                    let policy_loss = (surr * matrix(&factors, m, 1, d)).mean().neg();
                    let entropy = entropy(&actor, c.log_std_min);
                    let loss = policy_loss.clone() - entropy.clone() * c.entropy_coef;
                    let (kl, clipped) = kl_and_clip_fraction(ratio, log_ratio, c.clip);
                    let figures =
                        to_vec(Tensor::cat(vec![policy_loss, entropy, kl, clipped], 0).detach());
                    let mut grads = (loss * weight).backward();
                    let grads = GradientsParams::from_module(&mut grads, &actor);
                    (
                        grads,
                        figures.into_iter().map(|v| v * weight).collect::<Vec<_>>(),
                    )
                });
                let mut grads = GradientsParams::new();
                let mut figures = [0.0f32; 4];
                for (g, f) in results {
                    add_grads(actor, &mut grads, g);
                    figures.iter_mut().zip(f).for_each(|(s, v)| *s += v);
                }
                let norm = clip_global_norm(actor, &mut grads, c.max_grad_norm);
                let actor = trainer.actors.remove(agent);
                let actor = trainer.actor_optims[agent].step(c.actor_lr * anneal, actor, grads);
                trainer.actors.insert(agent, actor);
                sums[0] += figures[0] as f64;
                sums[1] += figures[1] as f64;
                sums[2] += to_vec(norm)[0] as f64;
                batches += 1;
                if epoch + 1 == c.epochs {
                    last[0] += figures[2] as f64;
                    last[1] += figures[3] as f64;
                    last_batches += 1;
                }
            }
        }
        // The factor for the agents after this one: this agent's new ratios.
        let r = &trainer.rollout;
        let all: Vec<usize> = (0..total).collect();
        let (obs, actions, old) = agent_rows(r, &all, agent);
        let actor = trainer.actors[agent].valid();
        let d = &trainer.device;
        let mean = actor.act(matrix(&obs, total, r.obs_dim, d));
        let new = to_vec(log_prob(
            &actor,
            c.log_std_min,
            mean,
            matrix(&actions, total, ACTION_DIM, d),
        ));
        for ((f, new), old) in factor.iter_mut().zip(new).zip(old) {
            *f *= (new - old).exp();
        }
    }
    UpdateMetrics {
        policy_loss: sums[0] / batches as f64,
        value_loss: value_sum / critic_batches as f64,
        entropy: sums[1] / batches as f64,
        approx_kl: last[0] / last_batches as f64,
        clip_fraction: last[1] / last_batches as f64,
        actor_grad_norm: sums[2] / batches as f64,
        critic_grad_norm: critic_norm_sum / critic_batches as f64,
        ..Default::default()
    }
}

/// Observations, actions and rollout log-probabilities of robot `agent` at env-steps `idx`.
fn agent_rows(
    r: &crate::rollout::Rollout,
    idx: &[usize],
    agent: usize,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let (n, od) = (r.agents, r.obs_dim);
    let mut obs = Vec::with_capacity(idx.len() * od);
    let mut actions = Vec::with_capacity(idx.len() * ACTION_DIM);
    let mut old = Vec::with_capacity(idx.len());
    for &i in idx {
        let row = i * n + agent;
        obs.extend_from_slice(&r.obs[row * od..(row + 1) * od]);
        actions.extend_from_slice(&r.actions[row * ACTION_DIM..(row + 1) * ACTION_DIM]);
        old.push(r.log_probs[row]);
    }
    (obs, actions, old)
}
