//! The PPO machinery every algorithm shares: the Gaussian policy's log-probability and
//! entropy, the clipped surrogate, the clipped Huber value loss, global gradient-norm clipping,
//! and gradients computed on shards of a minibatch in parallel threads.

use crate::nets::Actor;
use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};

/// 0.5 ln(2 pi), the Gaussian's normalising constant per dimension.
pub const HALF_LN_2PI: f32 = 0.918_938_5;

/// Log-probabilities `[rows, 1]` of `actions` under the actor's Gaussian with mean `mean`.
pub fn log_prob(actor: &Actor, mean: Tensor<2>, actions: Tensor<2>) -> Tensor<2> {
    let [_, dims] = mean.dims();
    let log_std = actor.log_std.val().unsqueeze::<2>();
    let z = (actions - mean) * log_std.clone().neg().exp();
    (z.powi_scalar(2) * -0.5 - log_std).sum_dim(1) - HALF_LN_2PI * dims as f32
}

/// Entropy of the actor's Gaussian (nats, one element).
pub fn entropy(actor: &Actor) -> Tensor<1> {
    (actor.log_std.val() + 0.5 + HALF_LN_2PI).sum()
}

/// The clipped surrogate `min(r A, clip(r) A)` per row, and the ratio `r`.
pub fn surrogate(
    log_probs: Tensor<2>,
    old_log_probs: Tensor<2>,
    advantages: Tensor<2>,
    clip: f32,
) -> (Tensor<2>, Tensor<2>, Tensor<2>) {
    let log_ratio = log_probs - old_log_probs;
    let ratio = log_ratio.clone().exp();
    let surrogate = (ratio.clone() * advantages.clone())
        .min_pair(ratio.clone().clamp(1.0 - clip, 1.0 + clip) * advantages);
    (surrogate, ratio, log_ratio)
}

/// Approximate KL to the rollout policy and the clipped fraction, one element each.
pub fn kl_and_clip_fraction(
    ratio: Tensor<2>,
    log_ratio: Tensor<2>,
    clip: f32,
) -> (Tensor<1>, Tensor<1>) {
    let kl = (ratio.clone() - 1.0 - log_ratio).mean();
    let clipped = ratio
        .sub_scalar(1.0)
        .abs()
        .greater_elem(clip)
        .float()
        .mean();
    (kl, clipped)
}

/// The value loss (normalised units): Huber, and with `value_clip > 0` the larger of the
/// clipped and unclipped losses around the rollout's predictions.
pub fn value_loss(
    values: Tensor<2>,
    value_preds: Tensor<2>,
    targets: Tensor<2>,
    value_clip: f32,
    huber_delta: f32,
) -> Tensor<1> {
    let error = targets.clone() - values.clone();
    if value_clip > 0.0 {
        let clipped = value_preds.clone() + (values - value_preds).clamp(-value_clip, value_clip);
        huber(error, huber_delta).max_pair(huber(targets - clipped, huber_delta))
    } else {
        huber(error, huber_delta)
    }
    .mean()
}

/// Huber loss of `error` with threshold `delta`, element-wise.
fn huber(error: Tensor<2>, delta: f32) -> Tensor<2> {
    let a = error.abs();
    let q = a.clone().clamp_max(delta);
    q.clone().powi_scalar(2) * 0.5 + (a - q) * delta
}

/// Scales the gradients of `module` so their global L2 norm is at most `max_norm`; returns the
/// norm before scaling as a one-element tensor. (burn's own clipping works per tensor.)
pub fn clip_global_norm<M: Module>(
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

/// Adds the gradients of `module`'s parameters in `other` into `sum`.
pub fn add_grads<M: Module>(module: &M, sum: &mut GradientsParams, mut other: GradientsParams) {
    struct Add<'a> {
        sum: &'a mut GradientsParams,
        other: &'a mut GradientsParams,
    }
    impl ModuleVisitor for Add<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.other.remove::<D>(param.id) {
                let total = match self.sum.remove::<D>(param.id) {
                    Some(s) => s + g,
                    None => g,
                };
                self.sum.register::<D>(param.id, total);
            }
        }
    }
    module.visit(&mut Add {
        sum,
        other: &mut other,
    });
}

/// A copy of `module` with its own autodiff graph: shards that backpropagate through their own
/// copies run in parallel (burn serialises graphs that share nodes). Parameter ids are kept,
/// so the copies' gradients step the original.
pub fn graph_copy<M: Module>(module: &M) -> M {
    module.valid().train()
}

/// `f(shard, range)` on `shards` contiguous ranges of `0..len` in parallel threads (the first on
/// this thread), results in shard order; ranges are empty when `len < shards`.
pub fn sharded<T: Send>(
    len: usize,
    shards: usize,
    f: impl Fn(std::ops::Range<usize>) -> T + Sync,
) -> Vec<T> {
    let shards = shards.clamp(1, len.max(1));
    let per = len.div_ceil(shards);
    let ranges: Vec<_> = (0..shards)
        .map(|s| (s * per).min(len)..((s + 1) * per).min(len))
        .collect();
    if shards == 1 {
        return vec![f(ranges[0].clone())];
    }
    std::thread::scope(|scope| {
        let f = &f;
        let handles: Vec<_> = ranges[1..]
            .iter()
            .cloned()
            .map(|r| scope.spawn(move || f(r)))
            .collect();
        let mut out = vec![f(ranges[0].clone())];
        out.extend(
            handles
                .into_iter()
                .map(|h| h.join().expect("a gradient shard panicked")),
        );
        out
    })
}

/// A `[rows, cols]` tensor of `values`.
pub fn matrix(values: &[f32], rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(values.to_vec(), [rows, cols]), device)
}

/// The optimiser of every network.
pub fn adam(eps: f32) -> ModuleOptimizer {
    AdamConfig::new().with_epsilon(eps).init()
}
