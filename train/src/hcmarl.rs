//! What HC-MARL adds to MAPPO (Feng et al., 2024; docs/training.md, "HC-MARL"): HC-MARL is the
//! MAPPO update of [`crate::trainer`] with a [`Consensus`] in front of actor and critic.
//!
//! - Per layer m a student MLP reads m rows of the robot's own history, `stride` apart, and
//!   gives logits over K classes; its class is the argmax. A teacher of the same shape moves
//!   only as an EMA of the student; the students learn only from the DINO loss (their own
//!   optimiser), the robots of one environment step being views of the same state.
//! - The layers' classes become tokens (class embedding + layer embedding); multi-head
//!   self-attention over the tokens, mean-pooled, gives `c_att`. The attention learns from the
//!   PPO losses through actor (`[o_i, c_att_i]`) and critic (`[state, mean_i c_att_i]`).
//! - The rollout stores the classes each robot acted on, so PPO recomputes `c_att` from them
//!   (the log-probabilities stay those of the rollout policy) while the students go on
//!   learning; the students train on the stored histories after the PPO epochs.

use crate::config::ConsensusConfig;
use crate::nets::{CONSENSUS_ID, MlpNet, orthogonal_matrix, param, to_vec};
use burn::module::{Module, Param};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::activation::{log_softmax, softmax};
use burn::tensor::{Device, Tensor, TensorData};
use hcswarm_bundle::onnx::{Activation, AttentionWeights, Mlp};
use rand::Rng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// The students of every layer, one burn module so one optimiser steps them.
#[derive(Module, Debug)]
pub struct Students {
    pub layers: Vec<MlpNet>,
}

/// Attention fusion of the layers' classes into the consensus vector.
#[derive(Module, Debug)]
pub struct Attention {
    /// `[K, C]`
    pub class_embedding: Param<Tensor<2>>,
    /// `[L, C]`
    pub layer_embedding: Param<Tensor<2>>,
    /// Query, key, value and output projections, `[C, C]` each (no bias, as `consensus.onnx`).
    pub w_query: Param<Tensor<2>>,
    pub w_key: Param<Tensor<2>>,
    pub w_value: Param<Tensor<2>>,
    pub w_out: Param<Tensor<2>>,
    #[module(skip)]
    pub heads: usize,
}

const ATTENTION_ID: u64 = CONSENSUS_ID + 50_000;

fn student_id(layer: usize) -> u64 {
    CONSENSUS_ID + 1_000 * layer as u64
}

impl Attention {
    fn new(config: &ConsensusConfig, rng: &mut ChaCha8Rng, device: &Device) -> Self {
        let (k, l, c) = (config.classes, config.layers, config.size);
        let mut normal =
            |n: usize| -> Vec<f32> { (0..n).map(|_| rng.sample(StandardNormal)).collect() };
        let class_embedding = normal(k * c);
        let layer_embedding = normal(l * c);
        let mut projection = || orthogonal_matrix(c, c, 1.0, rng);
        let [q, kk, v, mut o] = [projection(), projection(), projection(), projection()];
        if config.zero_output {
            o.iter_mut().for_each(|w| *w = 0.0);
        }
        let weights = AttentionWeights {
            class_embedding,
            layer_embedding,
            w_query: q,
            w_key: kk,
            w_value: v,
            w_out: o,
        };
        Self::from_values(&weights, config, device)
    }

    /// From the weights, row-major (a checkpoint's, or a fresh draw).
    pub fn from_values(
        values: &AttentionWeights,
        config: &ConsensusConfig,
        device: &Device,
    ) -> Self {
        let (k, l, c) = (config.classes, config.layers, config.size);
        let shapes = [[k, c], [l, c], [c, c], [c, c], [c, c], [c, c]];
        let tensors = values.clone().into_tensors();
        let mut params = tensors
            .iter()
            .zip(shapes)
            .enumerate()
            .map(|(i, (v, shape))| {
                param(
                    ATTENTION_ID + i as u64,
                    TensorData::new(v.clone(), shape),
                    device,
                )
            });
        let mut next = || params.next().expect("six tensors");
        Self {
            class_embedding: next(),
            layer_embedding: next(),
            w_query: next(),
            w_key: next(),
            w_value: next(),
            w_out: next(),
            heads: config.heads,
        }
    }

    /// The weights, row-major.
    pub fn values(&self) -> AttentionWeights {
        AttentionWeights {
            class_embedding: to_vec(self.class_embedding.val()),
            layer_embedding: to_vec(self.layer_embedding.val()),
            w_query: to_vec(self.w_query.val()),
            w_key: to_vec(self.w_key.val()),
            w_value: to_vec(self.w_value.val()),
            w_out: to_vec(self.w_out.val()),
        }
    }

    /// `c_att` `[rows, C]` of `classes` `[rows, L]`. `c_att` depends on the class tuple only,
    /// so the attention runs once per distinct tuple of the batch (at most K^L) and the rows
    /// pick their tuple's result; the gradient flows back through the pick.
    pub fn forward_classes(&self, classes: &[u8], k: usize, device: &Device) -> Tensor<2> {
        let l = self.layer_embedding.val().dims()[0];
        let rows = classes.len() / l;
        let mut tuples: std::collections::HashMap<&[u8], i64> = Default::default();
        let mut unique = Vec::new();
        let picks: Vec<i64> = classes
            .chunks_exact(l)
            .map(|tuple| {
                *tuples.entry(tuple).or_insert_with(|| {
                    unique.extend_from_slice(tuple);
                    (unique.len() / l - 1) as i64
                })
            })
            .collect();
        let distinct = unique.len() / l;
        let table = self.forward(one_hot(&unique, k, device), distinct);
        if distinct == rows && picks.iter().enumerate().all(|(i, &p)| p == i as i64) {
            return table;
        }
        let picks =
            Tensor::<1, burn::tensor::Int>::from_data(TensorData::new(picks, [rows]), device);
        table.select(0, picks)
    }

    /// `c_att` `[rows, C]` of the classes given one-hot, `[rows * L, K]` (row r's layers
    /// together), exactly the computation `consensus.onnx` does after its argmaxes.
    pub fn forward(&self, one_hot: Tensor<2>, rows: usize) -> Tensor<2> {
        let [l, c] = self.layer_embedding.val().dims();
        let (heads, hd) = (self.heads, c / self.heads);
        let tokens = one_hot
            .matmul(self.class_embedding.val())
            .reshape([rows, l, c])
            + self.layer_embedding.val().unsqueeze::<3>();
        let flat = tokens.reshape([rows * l, c]);
        // With a handful of tokens, broadcast products beat millions of tiny batched matmuls.
        let project = |w: &Param<Tensor<2>>| flat.clone().matmul(w.val());
        // q: [rows, L, 1, heads, hd]; k, v: [rows, 1, L, heads, hd].
        let q = project(&self.w_query).reshape([rows, l, 1, heads, hd]);
        let k = project(&self.w_key).reshape([rows, 1, l, heads, hd]);
        let v = project(&self.w_value).reshape([rows, 1, l, heads, hd]);
        // scores [rows, L (query), L (key), heads, 1], softmax over the keys.
        let scores = (q * k).sum_dim(4) * (1.0 / (hd as f32).sqrt());
        let weights = softmax(scores, 2);
        // attended [rows, L, heads, hd]
        let attended = (weights * v).sum_dim(2).reshape([rows * l, c]);
        attended
            .matmul(self.w_out.val())
            .reshape([rows, l, c])
            .mean_dim(1)
            .reshape([rows, c])
    }
}

/// Everything HC-MARL adds to a MAPPO run.
pub struct Consensus {
    pub config: ConsensusConfig,
    pub obs_dim: usize,
    /// Taken out only while the optimiser steps them.
    students: Option<Students>,
    attention: Option<Attention>,
    /// The teachers, EMA copies of the students (host weights; no gradient ever reaches them).
    pub teachers: Vec<Mlp>,
    /// Per layer, the running centre of the teacher's logits.
    pub centers: Vec<Vec<f32>>,
    pub student_optim: ModuleOptimizer,
    pub attention_optim: ModuleOptimizer,
}

/// The DINO step's figures, averaged over the minibatches of an update.
#[derive(Clone, Copy, Debug, Default)]
pub struct DinoFigures {
    pub loss: f64,
    pub teacher_momentum: f64,
}

/// How the classes of one layer were used in a rollout (collapse and agreement monitors).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LayerUsage {
    /// Distinct classes any robot held.
    pub classes_used: usize,
    /// Entropy of the class frequencies (nats; ln K when uniform, 0 when collapsed).
    pub usage_entropy: f64,
    /// Share of pairs of robots of the same environment and step holding the same class.
    pub agreement: f64,
    /// The agreement expected by chance from the frequencies (`sum_k p_k^2`).
    pub agreement_chance: f64,
}

impl Consensus {
    /// Fresh seeded builders and attention.
    pub fn new(
        config: &ConsensusConfig,
        obs_dim: usize,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        let students = Students {
            layers: (1..=config.layers)
                .map(|m| {
                    MlpNet::new(
                        &[m * obs_dim, config.hidden, config.classes],
                        Activation::Relu,
                        false,
                        1.0,
                        student_id(m),
                        rng,
                        device,
                    )
                })
                .collect(),
        };
        let attention = Attention::new(config, rng, device);
        let teachers = students.layers.iter().map(MlpNet::to_bundle).collect();
        let adam = || AdamConfig::new().init();
        Self {
            config: config.clone(),
            obs_dim,
            students: Some(students),
            attention: Some(attention),
            teachers,
            centers: vec![vec![0.0; config.classes]; config.layers],
            student_optim: adam(),
            attention_optim: adam(),
        }
    }

    /// Restores saved builders and attention (a checkpoint).
    #[allow(clippy::too_many_arguments)]
    pub fn from_parts(
        config: &ConsensusConfig,
        obs_dim: usize,
        students: &[Mlp],
        teachers: Vec<Mlp>,
        centers: Vec<Vec<f32>>,
        attention: &AttentionWeights,
        student_optim: ModuleOptimizer,
        attention_optim: ModuleOptimizer,
        device: &Device,
    ) -> Self {
        let students = Students {
            layers: students
                .iter()
                .enumerate()
                .map(|(i, mlp)| MlpNet::from_bundle(mlp, student_id(i + 1), device))
                .collect(),
        };
        Self {
            config: config.clone(),
            obs_dim,
            students: Some(students),
            attention: Some(Attention::from_values(attention, config, device)),
            teachers,
            centers,
            student_optim,
            attention_optim,
        }
    }

    pub fn students(&self) -> &Students {
        self.students
            .as_ref()
            .expect("students are back after each step")
    }

    pub fn attention(&self) -> &Attention {
        self.attention
            .as_ref()
            .expect("attention is back after each step")
    }

    /// Steps the attention with `grads` (from the PPO loss).
    pub fn step_attention(&mut self, lr: f64, grads: GradientsParams) {
        let attention = self.attention.take().expect("attention present");
        self.attention = Some(self.attention_optim.step(lr, attention, grads));
    }

    /// Rows of history the consensus reads.
    pub fn history(&self) -> usize {
        self.config.history()
    }

    /// The input of layer `m` (1-based) for each of `rows` histories `[rows, H, obs_dim]`.
    pub fn layer_input(&self, histories: &[f32], rows: usize, m: usize) -> Vec<f32> {
        layer_input(&self.config, self.obs_dim, histories, rows, m)
    }

    /// DINO passes over a rollout's stored histories (its `S` environment steps of `N` robots):
    /// `consensus.epochs` passes of `consensus.minibatches` student steps over a random
    /// `consensus.sample_fraction` of the stored steps, each minibatch's gradient on `shards`
    /// threads. The teacher momentum follows its cosine schedule over
    /// the run's student steps: from `progress` (this update's start, in [0, 1]) to
    /// `progress_end` (the next update's) across this update's steps. Frozen students
    /// (a control) take no step.
    pub fn train_builders(
        &mut self,
        rollout: &crate::rollout::Rollout,
        progress: f64,
        progress_end: f64,
        shards: usize,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> DinoFigures {
        let c = self.config.clone();
        if c.frozen_students {
            return DinoFigures {
                loss: f64::NAN,
                teacher_momentum: f64::NAN,
            };
        }
        let (histories, samples, agents) = (&rollout.histories, rollout.len(), rollout.agents);
        // The pass's share of the rollout (all of it by default), drawn anew each pass.
        let used = ((samples as f64 * c.sample_fraction).ceil() as usize).clamp(1, samples.max(1));
        let minibatches = c.minibatches.clamp(1, used);
        let steps = (c.epochs * minibatches).max(1);
        let mut step = 0usize;
        let mut momentum = teacher_momentum(c.teacher_momentum, progress);
        let (h, d) = (self.history(), self.obs_dim);
        let per_sample = agents * h * d;
        let mut order: Vec<usize> = (0..samples).collect();
        let (mut loss_sum, mut batches) = (0.0, 0usize);
        for _ in 0..c.epochs {
            order.shuffle(rng);
            let drawn = &order[..used.min(order.len())];
            for chunk in drawn.chunks(used.div_ceil(minibatches)) {
                let students = self.students.take().expect("students present");
                // The teachers as they are for this step (they move after it), built once.
                let teachers: Vec<MlpNet> = self
                    .teachers
                    .iter()
                    .map(|t| MlpNet::from_bundle(t, 0, device).valid())
                    .collect();
                let this = &*self;
                let count = crate::ppo::shard_count(chunk.len(), agents, shards);
                let results = crate::ppo::sharded(chunk.len(), count, shards, |range| {
                    let idx = &chunk[range];
                    let weight = idx.len() as f32 / chunk.len() as f32;
                    let copy = crate::ppo::graph_copy(&students);
                    let rows = idx.len() * agents;
                    let mut total = None;
                    let mut teacher_means = Vec::with_capacity(c.layers);
                    for (i, student) in copy.layers.iter().enumerate() {
                        let m = i + 1;
                        // Layer m's rows straight from the stored histories of these samples.
                        let mut input = Vec::with_capacity(rows * m * d);
                        for &sample in idx {
                            let stored = &histories[sample * per_sample..(sample + 1) * per_sample];
                            layer_input_into(&c, d, stored, agents, m, &mut input);
                        }
                        let x = matrix(input, rows, m * d, device);
                        let t_logits = teachers[i].forward(x.clone().inner());
                        teacher_means.push(to_vec(t_logits.clone().mean_dim(0) * weight));
                        let shape = [idx.len(), agents, c.classes];
                        let loss = dino_loss(
                            student.forward(x).reshape(shape),
                            t_logits.reshape(shape),
                            &this.centers[i],
                            c.student_temperature,
                            c.teacher_temperature,
                        );
                        total = Some(match total {
                            Some(t) => t + loss,
                            None => loss,
                        });
                    }
                    let total = total.expect("at least one layer") * weight;
                    let value = to_vec(total.clone().detach())[0];
                    let grads = GradientsParams::from_grads(total.backward(), &copy);
                    (grads, value, teacher_means)
                });
                let mut grads = GradientsParams::new();
                let mut teacher_means = vec![vec![0.0f32; c.classes]; c.layers];
                for (g, value, means) in results {
                    crate::ppo::add_grads(&students, &mut grads, g);
                    loss_sum += value as f64;
                    for (sum, m) in teacher_means.iter_mut().zip(means) {
                        sum.iter_mut().zip(m).for_each(|(s, v)| *s += v);
                    }
                }
                batches += 1;
                let at = progress + (progress_end - progress) * step as f64 / steps as f64;
                momentum = teacher_momentum(c.teacher_momentum, at);
                step += 1;
                let students = self.student_optim.step(c.lr, students, grads);
                for (i, student) in students.layers.iter().enumerate() {
                    ema(&mut self.teachers[i], &student.to_bundle(), momentum);
                    for (centre, mean) in self.centers[i].iter_mut().zip(&teacher_means[i]) {
                        *centre = c.center_momentum * *centre + (1.0 - c.center_momentum) * mean;
                    }
                }
                self.students = Some(students);
            }
        }
        DinoFigures {
            loss: loss_sum / batches.max(1) as f64,
            teacher_momentum: momentum as f64,
        }
    }
}

/// The DINO loss of one layer, averaged over samples: for each sample (an environment step)
/// `-sum_{i != j} sum_k P_T(x_j)_k log P_S(x_i)_k` over its robots, with
/// `P_S = softmax(s / tau_s)` and `P_T = softmax((t - centre) / tau_t)`. `student` and
/// `teacher` are logits `[samples, robots, K]`; the teacher is treated as a constant.
pub fn dino_loss(
    student: Tensor<3>,
    teacher: Tensor<3>,
    center: &[f32],
    tau_s: f32,
    tau_t: f32,
) -> Tensor<1> {
    let device = student.device();
    let [samples, _, k] = student.dims();
    let centre = Tensor::<1>::from_data(
        TensorData::new(center.to_vec(), [k]),
        &device.clone().inner(),
    )
    .reshape([1, 1, k]);
    let p_t = softmax((teacher.inner() - centre) / tau_t, 2);
    let log_p_s = log_softmax(student / tau_s, 2);
    // sum_{i != j} p_j . log q_i = (sum_j p_j) . (sum_i log q_i) - sum_i p_i . log q_i
    let all_pairs = (p_t.clone().sum_dim(1) * log_p_s.clone().sum_dim(1)).sum_dim(2);
    let same = (p_t * log_p_s).sum_dim(2).sum_dim(1);
    let cross = (all_pairs - same).reshape([samples]);
    cross.mean().neg()
}

/// The teacher's EMA momentum at `progress` through the run: `base` rising to 1 on a cosine.
pub fn teacher_momentum(base: f32, progress: f64) -> f32 {
    let p = progress.clamp(0.0, 1.0);
    1.0 - (1.0 - base) * (((std::f64::consts::PI * p).cos() + 1.0) / 2.0) as f32
}

/// `teacher = momentum * teacher + (1 - momentum) * student`, weight by weight.
pub fn ema(teacher: &mut Mlp, student: &Mlp, momentum: f32) {
    for (t, s) in teacher.layers.iter_mut().zip(&student.layers) {
        for (a, b) in t.weight.iter_mut().zip(&s.weight) {
            *a = momentum * *a + (1.0 - momentum) * b;
        }
        for (a, b) in t.bias.iter_mut().zip(&s.bias) {
            *a = momentum * *a + (1.0 - momentum) * b;
        }
    }
}

/// Class usage per layer in `classes` `[samples, robots, L]`.
pub fn layer_usage(
    classes: &[u8],
    samples: usize,
    agents: usize,
    layers: usize,
    k: usize,
) -> Vec<LayerUsage> {
    (0..layers)
        .map(|l| {
            let mut counts = vec![0usize; k];
            let (mut same, mut pairs) = (0usize, 0usize);
            for s in 0..samples {
                let class = |i: usize| classes[(s * agents + i) * layers + l] as usize;
                for i in 0..agents {
                    counts[class(i)] += 1;
                    for j in i + 1..agents {
                        pairs += 1;
                        same += (class(i) == class(j)) as usize;
                    }
                }
            }
            let total = (samples * agents).max(1) as f64;
            let p: Vec<f64> = counts.iter().map(|&c| c as f64 / total).collect();
            LayerUsage {
                classes_used: counts.iter().filter(|&&c| c > 0).count(),
                usage_entropy: -p
                    .iter()
                    .filter(|&&q| q > 0.0)
                    .map(|q| q * q.ln())
                    .sum::<f64>(),
                agreement: if pairs == 0 {
                    f64::NAN
                } else {
                    same as f64 / pairs as f64
                },
                agreement_chance: p.iter().map(|q| q * q).sum(),
            }
        })
        .collect()
}

/// The input of layer `m` (1-based) for each of `rows` histories `[rows, H, obs_dim]`:
/// rows `0, s, ..., (m - 1) s`, concatenated.
pub fn layer_input(
    config: &ConsensusConfig,
    obs_dim: usize,
    histories: &[f32],
    rows: usize,
    m: usize,
) -> Vec<f32> {
    let mut out = Vec::with_capacity(rows * m * obs_dim);
    layer_input_into(config, obs_dim, histories, rows, m, &mut out);
    out
}

/// [`layer_input`], appended to `out`.
fn layer_input_into(
    config: &ConsensusConfig,
    obs_dim: usize,
    histories: &[f32],
    rows: usize,
    m: usize,
    out: &mut Vec<f32>,
) {
    let (h, d, s) = (config.history(), obs_dim, config.stride);
    for history in histories.chunks_exact(h * d).take(rows) {
        for j in 0..m {
            out.extend_from_slice(&history[j * s * d..(j * s + 1) * d]);
        }
    }
}

/// Each row's class per layer, `[rows, L]`: the student's first maximal logit (ONNX ArgMax's
/// choice), so the exported model picks the same classes.
pub fn classes(
    config: &ConsensusConfig,
    obs_dim: usize,
    students: &Students,
    histories: &[f32],
    rows: usize,
) -> Vec<u8> {
    let (l, k) = (config.layers, config.classes);
    let mut classes = vec![0u8; rows * l];
    let device = students.layers[0].layers[0].weight.val().device();
    for (i, student) in students.layers.iter().enumerate() {
        let m = i + 1;
        let input = layer_input(config, obs_dim, histories, rows, m);
        let logits = to_vec(student.forward(matrix(input, rows, m * obs_dim, &device)));
        for (r, row) in logits.chunks_exact(k).enumerate() {
            classes[r * l + i] = first_argmax(row) as u8;
        }
    }
    classes
}

/// One-hot `[classes.len(), k]` of `classes`.
pub fn one_hot(classes: &[u8], k: usize, device: &Device) -> Tensor<2> {
    let mut values = vec![0.0f32; classes.len() * k];
    for (i, &c) in classes.iter().enumerate() {
        values[i * k + c as usize] = 1.0;
    }
    matrix(values, classes.len(), k, device)
}

/// Index of the first maximum (ONNX ArgMax's tie rule).
pub fn first_argmax(values: &[f32]) -> usize {
    values
        .iter()
        .enumerate()
        .fold((0, f32::NEG_INFINITY), |best, (k, &v)| {
            if v > best.1 { (k, v) } else { best }
        })
        .0
}

fn matrix(values: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(values, [rows, cols]), device)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn momentum_rises_from_base_to_one() {
        assert!((teacher_momentum(0.996, 0.0) - 0.996).abs() < 1e-7);
        assert!((teacher_momentum(0.996, 0.5) - 0.998).abs() < 1e-6);
        assert_eq!(teacher_momentum(0.996, 1.0), 1.0);
    }

    #[test]
    fn usage_counts_agreement_against_chance() {
        // Two samples of three robots, one layer: [0, 0, 1] and [1, 1, 1].
        let u = layer_usage(&[0, 0, 1, 1, 1, 1], 2, 3, 1, 4)[0];
        assert_eq!(u.classes_used, 2);
        assert!((u.agreement - 4.0 / 6.0).abs() < 1e-12);
        let (p0, p1) = (2.0 / 6.0, 4.0 / 6.0);
        assert!((u.agreement_chance - (p0 * p0 + p1 * p1)).abs() < 1e-12);
        let h: f64 = -(p0 * f64::ln(p0) + p1 * f64::ln(p1));
        assert!((u.usage_entropy - h).abs() < 1e-12);
    }

    fn softmax_f64(x: &[f64], tau: f64) -> Vec<f64> {
        let max = x.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let e: Vec<f64> = x.iter().map(|v| ((v - max) / tau).exp()).collect();
        let s: f64 = e.iter().sum();
        e.iter().map(|v| v / s).collect()
    }

    #[test]
    fn dino_loss_matches_the_pairwise_sum_computed_by_hand() {
        // Two samples, three robots, three classes.
        let s: Vec<f32> = (0..18).map(|i| ((i * 7 % 5) as f32 - 2.0) * 0.3).collect();
        let t: Vec<f32> = (0..18).map(|i| ((i * 3 % 4) as f32 - 1.5) * 0.2).collect();
        let center = [0.1f32, -0.2, 0.05];
        let (tau_s, tau_t) = (0.1, 0.04);
        let device = Device::flex().autodiff();
        let tensor =
            |v: &[f32]| Tensor::<3>::from_data(TensorData::new(v.to_vec(), [2, 3, 3]), &device);
        let got = to_vec(dino_loss(tensor(&s), tensor(&t), &center, tau_s, tau_t))[0] as f64;
        let mut want = 0.0;
        for sample in 0..2 {
            let row = |v: &[f32], i: usize| -> Vec<f64> {
                v[(sample * 3 + i) * 3..(sample * 3 + i + 1) * 3]
                    .iter()
                    .map(|&x| x as f64)
                    .collect()
            };
            for i in 0..3 {
                for j in 0..3 {
                    if i == j {
                        continue;
                    }
                    let centred: Vec<f64> = row(&t, j)
                        .iter()
                        .zip(center)
                        .map(|(a, c)| a - c as f64)
                        .collect();
                    let p_t = softmax_f64(&centred, tau_t as f64);
                    let p_s = softmax_f64(&row(&s, i), tau_s as f64);
                    want -= p_t.iter().zip(&p_s).map(|(p, q)| p * q.ln()).sum::<f64>();
                }
            }
        }
        want /= 2.0;
        assert!(
            (got - want).abs() < 1e-3 * want.abs().max(1.0),
            "{got} vs {want}"
        );
    }

    #[test]
    fn builders_learn_by_dino_the_teacher_moves_by_ema_and_the_centre_by_its_momentum() {
        let config = ConsensusConfig {
            layers: 2,
            stride: 2,
            minibatches: 1,
            ..ConsensusConfig::default()
        };
        let device = Device::flex().autodiff();
        let mut rng = crate::nets::init_rng(4);
        let mut consensus = Consensus::new(&config, 5, &mut rng, &device);
        consensus.centers[0] = vec![0.3, -0.1, 0.0, 0.2];
        let (samples, agents, h) = (6, 3, config.history());
        let mut rollout = crate::rollout::Rollout::new(1, samples, agents, 5, 1, Some((h, 2)));
        rollout
            .histories
            .iter_mut()
            .enumerate()
            .for_each(|(i, v)| *v = ((i * 13 % 17) as f32 / 8.0) - 1.0);
        let histories = rollout.histories.clone();
        let teachers_before = consensus.teachers.clone();
        let centers_before = consensus.centers.clone();
        let students_before: Vec<Mlp> = consensus
            .students()
            .layers
            .iter()
            .map(MlpNet::to_bundle)
            .collect();
        let attention_before = consensus.attention().values();
        let progress = 0.25;
        let mut step_rng = crate::nets::init_rng(5);
        consensus.train_builders(&rollout, progress, 0.5, 2, &mut step_rng, &device);
        let momentum = teacher_momentum(config.teacher_momentum, progress);
        let rows = samples * agents;
        for l in 0..config.layers {
            let student = consensus.students().layers[l].to_bundle();
            assert_ne!(student, students_before[l], "student {l} learnt nothing");
            let mut expected = teachers_before[l].clone();
            ema(&mut expected, &student, momentum);
            for (a, b) in expected.layers.iter().zip(&consensus.teachers[l].layers) {
                for (x, y) in a
                    .weight
                    .iter()
                    .chain(&a.bias)
                    .zip(b.weight.iter().chain(&b.bias))
                {
                    assert!((x - y).abs() < 1e-6, "teacher {l} is not the EMA");
                }
            }
            // Centre: momentum towards the batch mean of the teacher's logits (before the EMA).
            let input = consensus.layer_input(&histories, rows, l + 1);
            let d = (l + 1) * 5;
            let mut mean = vec![0.0f32; config.classes];
            for r in 0..rows {
                let logits = teachers_before[l].forward(&input[r * d..(r + 1) * d]);
                mean.iter_mut()
                    .zip(logits)
                    .for_each(|(m, v)| *m += v / rows as f32);
            }
            for k in 0..config.classes {
                let want = config.center_momentum * centers_before[l][k]
                    + (1.0 - config.center_momentum) * mean[k];
                assert!(
                    (consensus.centers[l][k] - want).abs() < 1e-5,
                    "centre {l}/{k}"
                );
            }
        }
        assert_eq!(
            consensus.attention().values(),
            attention_before,
            "the DINO step must leave the attention alone"
        );
    }

    #[test]
    fn a_zero_output_projection_starts_every_consensus_at_zero_and_changes_nothing_else() {
        let device = Device::flex().autodiff();
        let zero = ConsensusConfig::default();
        assert!(zero.zero_output, "the zero start is the default");
        let orthogonal = ConsensusConfig {
            zero_output: false,
            ..ConsensusConfig::default()
        };
        let a = Consensus::new(&orthogonal, 5, &mut crate::nets::init_rng(3), &device);
        let b = Consensus::new(&zero, 5, &mut crate::nets::init_rng(3), &device);
        let (va, vb) = (a.attention().values(), b.attention().values());
        assert_eq!(
            AttentionWeights {
                w_out: Vec::new(),
                ..va.clone()
            },
            AttentionWeights {
                w_out: Vec::new(),
                ..vb.clone()
            },
            "embeddings and q/k/v as the orthogonal start"
        );
        assert!(va.w_out.iter().any(|&w| w != 0.0));
        assert!(vb.w_out.iter().all(|&w| w == 0.0));
        // Every class tuple of K = 4, L = 3.
        let tuples: Vec<u8> = (0..64u8).flat_map(|t| [t % 4, t / 4 % 4, t / 16]).collect();
        let c_att = to_vec(b.attention().forward_classes(&tuples, 4, &device));
        assert!(c_att.iter().all(|&v| v == 0.0));
        let c_att = to_vec(a.attention().forward_classes(&tuples, 4, &device));
        assert!(c_att.iter().any(|&v| v != 0.0));
    }

    #[test]
    fn first_maximum_wins_ties() {
        assert_eq!(first_argmax(&[0.5, 2.0, 2.0, 1.0]), 1);
        assert_eq!(first_argmax(&[3.0, 3.0]), 0);
    }

    fn builder_rollout(config: &ConsensusConfig) -> crate::rollout::Rollout {
        let (samples, agents, h) = (8, 3, config.history());
        let mut rollout =
            crate::rollout::Rollout::new(1, samples, agents, 5, 1, Some((h, config.layers)));
        rollout
            .histories
            .iter_mut()
            .enumerate()
            .for_each(|(i, v)| *v = ((i * 7 % 11) as f32 / 5.0) - 1.0);
        rollout
    }

    #[test]
    fn the_teacher_momentum_follows_the_student_steps_across_an_update() {
        let config = ConsensusConfig {
            layers: 2,
            stride: 2,
            minibatches: 4,
            ..ConsensusConfig::default()
        };
        let device = Device::flex().autodiff();
        let rollout = builder_rollout(&config);
        // (settings, how far on the last step's momentum is): the last of four steps is 3/4 of
        // the way on; a quarter of the 8 stored steps is 2, so at most 2 minibatches, the last
        // 1/2 of the way on.
        let quarter = ConsensusConfig {
            sample_fraction: 0.25,
            ..config.clone()
        };
        for (config, last) in [(config, 0.75), (quarter, 0.5)] {
            let mut consensus = Consensus::new(&config, 5, &mut crate::nets::init_rng(1), &device);
            let figures = consensus.train_builders(
                &rollout,
                0.2,
                0.6,
                1,
                &mut crate::nets::init_rng(2),
                &device,
            );
            let want = teacher_momentum(config.teacher_momentum, 0.2 + 0.4 * last);
            assert!(
                (figures.teacher_momentum - f64::from(want)).abs() < 1e-6,
                "{figures:?}"
            );
            assert!(figures.loss.is_finite());
        }
    }

    #[test]
    fn frozen_students_never_move() {
        let config = ConsensusConfig {
            layers: 2,
            stride: 2,
            frozen_students: true,
            ..ConsensusConfig::default()
        };
        let device = Device::flex().autodiff();
        let mut consensus = Consensus::new(&config, 5, &mut crate::nets::init_rng(1), &device);
        let before: Vec<Mlp> = consensus
            .students()
            .layers
            .iter()
            .map(MlpNet::to_bundle)
            .collect();
        let teachers = consensus.teachers.clone();
        let rollout = builder_rollout(&config);
        let figures = consensus.train_builders(
            &rollout,
            0.0,
            1.0,
            1,
            &mut crate::nets::init_rng(2),
            &device,
        );
        let after: Vec<Mlp> = consensus
            .students()
            .layers
            .iter()
            .map(MlpNet::to_bundle)
            .collect();
        assert_eq!(after, before);
        assert_eq!(consensus.teachers, teachers);
        assert!(figures.loss.is_nan());
    }
}
