//! The PPO machinery every algorithm shares: the Gaussian policy's log-probability and
//! entropy, the clipped surrogate, the clipped Huber value loss, global gradient-norm clipping,
//! and gradients computed on shards of a minibatch in parallel threads.

use crate::nets::Actor;
use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};

/// 0.5 ln(2 pi), the Gaussian's normalising constant per dimension.
pub const HALF_LN_2PI: f32 = 0.918_938_5;

/// Log-probabilities `[rows, 1]` of `actions` under the actor's Gaussian with mean `mean`
/// (`floor`: the config's `log_std_min`).
pub fn log_prob(
    actor: &Actor,
    floor: Option<f32>,
    mean: Tensor<2>,
    actions: Tensor<2>,
) -> Tensor<2> {
    let [_, dims] = mean.dims();
    let log_std = actor.effective_log_std(floor).unsqueeze::<2>();
    let z = (actions - mean) * log_std.clone().neg().exp();
    (z.powi_scalar(2) * -0.5 - log_std).sum_dim(1) - HALF_LN_2PI * dims as f32
}

/// Entropy of the actor's Gaussian (nats, one element; `floor`: the config's `log_std_min`).
pub fn entropy(actor: &Actor, floor: Option<f32>) -> Tensor<1> {
    (actor.effective_log_std(floor) + 0.5 + HALF_LN_2PI).sum()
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

/// Most robot-rows one gradient shard backpropagates at once: beyond this the activations of a
/// 64-unit layer leave the core's L2 cache and each row costs more (measured: HAPPO's
/// 2048-row actor minibatches ran faster per row than MAPPO's 10 240-row ones).
pub const SHARD_ROWS: usize = 2048;

/// How many shards a minibatch of `len` items of `rows_per_item` robot-rows takes: at least
/// one per thread, and enough that none exceeds [`SHARD_ROWS`].
pub fn shard_count(len: usize, rows_per_item: usize, threads: usize) -> usize {
    threads
        .max((len * rows_per_item).div_ceil(SHARD_ROWS))
        .clamp(1, len.max(1))
}

/// `f(range)` on `shards` contiguous ranges of `0..len`, on at most `threads` threads (each
/// taking a contiguous run of shards; the first run on this thread), results in shard order.
/// The results, and so every sum over them, do not depend on timing.
pub fn sharded<T: Send>(
    len: usize,
    shards: usize,
    threads: usize,
    f: impl Fn(std::ops::Range<usize>) -> T + Sync,
) -> Vec<T> {
    let shards = shards.clamp(1, len.max(1));
    let per = len.div_ceil(shards);
    let ranges: Vec<_> = (0..shards)
        .map(|s| (s * per).min(len)..((s + 1) * per).min(len))
        .collect();
    let threads = threads.clamp(1, shards);
    if threads == 1 {
        return ranges.into_iter().map(&f).collect();
    }
    let per_thread = shards.div_ceil(threads);
    let runs: Vec<&[std::ops::Range<usize>]> = ranges.chunks(per_thread).collect();
    std::thread::scope(|scope| {
        let f = &f;
        let handles: Vec<_> = runs[1..]
            .iter()
            .map(|run| scope.spawn(move || run.iter().cloned().map(f).collect::<Vec<T>>()))
            .collect();
        let mut out: Vec<T> = runs[0].iter().cloned().map(f).collect();
        for h in handles {
            out.extend(h.join().expect("a gradient shard panicked"));
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::{LOG_STD_MAX, init_rng, to_vec};
    use hcswarm_bundle::onnx::Activation;

    #[test]
    fn the_entropy_bonus_cannot_widen_the_policy_past_the_cap() {
        let device = Device::flex().autodiff();
        let actor = |log_std_init| {
            let mut rng = init_rng(3);
            Actor::new(
                3,
                &[4],
                Activation::Relu,
                log_std_init,
                0,
                &mut rng,
                &device,
            )
        };
        // Below the cap the entropy is the Gaussian's and pulls the log-std up.
        let inside = actor(-0.5);
        let h = entropy(&inside, None);
        assert!((to_vec(h.clone())[0] - 2.0 * (-0.5 + 0.5 + HALF_LN_2PI)).abs() < 1e-6);
        let grads = h.backward();
        assert_eq!(
            to_vec(inside.log_std.val().grad(&grads).unwrap()),
            [1.0, 1.0]
        );
        // Above it the policy samples with the capped deviation and the bonus gives nothing.
        let outside = actor(2.0);
        assert_eq!(to_vec(outside.effective_log_std(None)), [LOG_STD_MAX; 2]);
        let h = entropy(&outside, None);
        assert!((to_vec(h.clone())[0] - 2.0 * (LOG_STD_MAX + 0.5 + HALF_LN_2PI)).abs() < 1e-6);
        let grads = h.backward();
        let grad = outside.log_std.val().grad(&grads).map(to_vec);
        assert!(
            grad.as_ref().is_none_or(|g| g.iter().all(|&v| v == 0.0)),
            "gradient past the cap: {grad:?}"
        );
    }

    #[test]
    fn a_floor_holds_the_noise_however_sharp_the_policy_would_be() {
        let device = Device::flex().autodiff();
        let mut rng = init_rng(3);
        let actor = Actor::new(3, &[4], Activation::Relu, -4.0, 0, &mut rng, &device);
        let floor = Some(-2.0);
        assert_eq!(to_vec(actor.effective_log_std(floor)), [-2.0; 2]);
        assert_eq!(to_vec(actor.effective_log_std(None)), [-4.0; 2]);
        // Sampling and the losses see the floor; nothing pulls the learned vector below it.
        let mean = Tensor::<2>::zeros([1, 2], &device);
        let actions = Tensor::<2>::from_data(TensorData::new(vec![0.1f32, -0.1], [1, 2]), &device);
        let lp = log_prob(&actor, floor, mean, actions);
        let expected =
            -(2.0 * 0.5 * (0.1f32 / (-2.0f32).exp()).powi(2) - 2.0 * 2.0) - 2.0 * HALF_LN_2PI;
        assert!(
            (to_vec(lp.clone())[0] - expected).abs() < 1e-4,
            "{:?}",
            to_vec(lp.clone())
        );
        let grads = (lp.sum() + entropy(&actor, floor)).backward();
        let grad = actor.log_std.val().grad(&grads).map(to_vec);
        assert!(
            grad.as_ref().is_none_or(|g| g.iter().all(|&v| v == 0.0)),
            "gradient below the floor: {grad:?}"
        );
    }

    #[test]
    fn shards_cover_the_range_in_order_on_any_thread_count() {
        for threads in [1, 2, 3] {
            let ranges = sharded(10, 4, threads, |r| r);
            assert_eq!(ranges, vec![0..3, 3..6, 6..9, 9..10], "{threads} threads");
        }
        assert_eq!(sharded(2, 5, 2, |r| r), vec![0..1, 1..2]);
    }

    #[test]
    fn shard_count_keeps_every_shard_within_the_cache_budget() {
        assert_eq!(shard_count(2048, 5, 2), 5);
        assert_eq!(shard_count(2048, 1, 2), 2);
        assert_eq!(shard_count(100, 1, 1), 1);
        assert_eq!(shard_count(3, 10_000, 2), 3, "never more shards than items");
    }
}
