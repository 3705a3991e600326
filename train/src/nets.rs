//! The actor and critic networks as burn modules, and their conversion to the bundle's
//! framework-free [`Mlp`] for ONNX export.

use burn::module::{Module, Param, ParamId};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use hcswarm_bundle::onnx::{Activation, Dense as BundleDense, Mlp};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// A fully connected layer `y = x W + b`, `W` stored `[inputs, outputs]` (the bundle's layout).
#[derive(Module, Debug)]
pub struct Dense {
    pub weight: Param<Tensor<2>>,
    pub bias: Param<Tensor<1>>,
}

impl Dense {
    /// A layer with orthogonal weights scaled by `gain` and zero bias (the MAPPO initialisation).
    /// Parameters get ids `id` (weight) and `id + 1` (bias).
    pub fn orthogonal(
        inputs: usize,
        outputs: usize,
        gain: f32,
        id: u64,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        let weight = orthogonal_matrix(inputs, outputs, gain, rng);
        Self::from_values(&weight, &vec![0.0; outputs], inputs, outputs, id, device)
    }

    /// A layer holding the given row-major `[inputs, outputs]` weights and bias.
    pub fn from_values(
        weight: &[f32],
        bias: &[f32],
        inputs: usize,
        outputs: usize,
        id: u64,
        device: &Device,
    ) -> Self {
        Self {
            weight: param(
                id,
                TensorData::new(weight.to_vec(), [inputs, outputs]),
                device,
            ),
            bias: param(id + 1, TensorData::new(bias.to_vec(), [outputs]), device),
        }
    }

    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        x.matmul(self.weight.val()) + self.bias.val().unsqueeze::<2>()
    }

    fn to_bundle(&self) -> BundleDense {
        let [inputs, outputs] = self.weight.val().dims();
        BundleDense {
            inputs,
            outputs,
            weight: to_vec(self.weight.val()),
            bias: to_vec(self.bias.val()),
        }
    }
}

/// A multi-layer perceptron with one hidden activation and an optional tanh on the output.
#[derive(Module, Debug)]
pub struct MlpNet {
    pub layers: Vec<Dense>,
    #[module(skip)]
    pub hidden_activation: Activation,
    #[module(skip)]
    pub tanh_output: bool,
}

impl MlpNet {
    /// Orthogonal initialisation: hidden layers with gain sqrt(2) (ReLU) or 5/3 (tanh), the
    /// output layer with `output_gain`. Layer `i` has parameter ids `id + 2i`, `id + 2i + 1`.
    pub fn new(
        sizes: &[usize],
        activation: Activation,
        tanh_output: bool,
        output_gain: f32,
        id: u64,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        let hidden_gain = match activation {
            Activation::Relu => 2f32.sqrt(),
            Activation::Tanh => 5.0 / 3.0,
        };
        let last = sizes.len() - 2;
        let layers = sizes
            .windows(2)
            .enumerate()
            .map(|(i, w)| {
                let gain = if i == last { output_gain } else { hidden_gain };
                Dense::orthogonal(w[0], w[1], gain, id + 2 * i as u64, rng, device)
            })
            .collect();
        Self {
            layers,
            hidden_activation: activation,
            tanh_output,
        }
    }

    /// Rebuilds a network from its bundle form, with the ids [`MlpNet::new`] gives.
    pub fn from_bundle(mlp: &Mlp, id: u64, device: &Device) -> Self {
        Self {
            layers: mlp
                .layers
                .iter()
                .enumerate()
                .map(|(i, l)| {
                    let id = id + 2 * i as u64;
                    Dense::from_values(&l.weight, &l.bias, l.inputs, l.outputs, id, device)
                })
                .collect(),
            hidden_activation: mlp.hidden_activation,
            tanh_output: mlp.output_activation == Some(Activation::Tanh),
        }
    }

    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        let mut h = x;
        for (i, layer) in self.layers.iter().enumerate() {
            h = layer.forward(h);
            if i < last {
                h = match self.hidden_activation {
                    Activation::Relu => relu(h),
                    Activation::Tanh => h.tanh(),
                };
            } else if self.tanh_output {
                h = h.tanh();
            }
        }
        h
    }

    /// The framework-free copy the exporter writes as ONNX.
    pub fn to_bundle(&self) -> Mlp {
        Mlp {
            layers: self.layers.iter().map(Dense::to_bundle).collect(),
            hidden_activation: self.hidden_activation,
            output_activation: self.tanh_output.then_some(Activation::Tanh),
        }
    }
}

/// Cap of the actor's log standard deviation: a standard deviation of 1, the half-width of the
/// action range. Sampled actions are clipped to [-1, 1], so a wider Gaussian acts almost the
/// same (bang-bang noise) while the entropy bonus keeps paying for it: without the cap, a task
/// whose returns barely depend on the policy (Predator-Prey before its first captures) drove
/// the standard deviation past 15 and the policy into noise (docs/results/training-notebook.md,
/// "The action noise and the progress term").
pub const LOG_STD_MAX: f32 = 0.0;

/// The shared actor: a diagonal Gaussian whose mean is the tanh-squashed MLP output (the
/// deterministic action, in [-1, 1]) and whose log standard deviation is a learned vector.
#[derive(Module, Debug)]
pub struct Actor {
    pub mean: MlpNet,
    pub log_std: Param<Tensor<1>>,
}

impl Actor {
    /// Actor number `index` (0 for a shared actor; HAPPO's agent index otherwise) reading
    /// `input_dim` values (the observation, plus the consensus for HC-MARL).
    pub fn new(
        input_dim: usize,
        hidden: &[usize],
        activation: Activation,
        log_std_init: f32,
        index: usize,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        let sizes = layer_sizes(input_dim, hidden, ACTION_DIM);
        let (mean_id, log_std_id) = actor_ids(index);
        Self {
            mean: MlpNet::new(&sizes, activation, true, 0.01, mean_id, rng, device),
            log_std: Self::log_std_param(&[log_std_init; ACTION_DIM], log_std_id, device),
        }
    }

    /// Rebuilds actor number `index` from its mean network and log standard deviations.
    pub fn from_parts(mean: &Mlp, log_std: &[f32], index: usize, device: &Device) -> Self {
        let (mean_id, log_std_id) = actor_ids(index);
        Self {
            mean: MlpNet::from_bundle(mean, mean_id, device),
            log_std: Self::log_std_param(log_std, log_std_id, device),
        }
    }

    fn log_std_param(values: &[f32], id: u64, device: &Device) -> Param<Tensor<1>> {
        param(id, TensorData::new(values.to_vec(), [values.len()]), device)
    }

    /// The log standard deviation the policy samples with: the learned vector, capped at
    /// [`LOG_STD_MAX`] and, where the config sets one, held at `floor` or above.
    pub fn effective_log_std(&self, floor: Option<f32>) -> Tensor<1> {
        let capped = self.log_std.val().clamp_max(LOG_STD_MAX);
        match floor {
            Some(floor) => capped.clamp_min(floor),
            None => capped,
        }
    }

    /// The deterministic action (the mean) of each row of `obs`.
    pub fn act(&self, obs: Tensor<2>) -> Tensor<2> {
        self.mean.forward(obs)
    }
}

/// The centralised critic: the team value of the global state.
#[derive(Module, Debug)]
pub struct Critic {
    pub value: MlpNet,
}

impl Critic {
    /// A critic reading `state_dim` values (the global state, plus the team's mean consensus
    /// for HC-MARL).
    pub fn new(
        state_dim: usize,
        hidden: &[usize],
        activation: Activation,
        rng: &mut ChaCha8Rng,
        device: &Device,
    ) -> Self {
        let sizes = layer_sizes(state_dim, hidden, 1);
        Self {
            value: MlpNet::new(&sizes, activation, false, 1.0, CRITIC_ID, rng, device),
        }
    }

    /// Rebuilds a critic from its value network.
    pub fn from_parts(value: &Mlp, device: &Device) -> Self {
        Self {
            value: MlpNet::from_bundle(value, CRITIC_ID, device),
        }
    }
}

/// Actions are the planar velocity of the projected point, two numbers.
pub const ACTION_DIM: usize = 2;

// Fixed parameter ids, so a checkpoint's optimiser state finds its parameters again. Actor k
// (HAPPO) is offset by k * ACTOR_STRIDE; actor 0 keeps the ids of the first format.
const ACTOR_ID: u64 = 1_000;
const LOG_STD_ID: u64 = 1_999;
const ACTOR_STRIDE: u64 = 100_000;
const CRITIC_ID: u64 = 2_000;
/// First id of HC-MARL's consensus parameters (students, then attention).
pub(crate) const CONSENSUS_ID: u64 = 10_000;

fn actor_ids(index: usize) -> (u64, u64) {
    let offset = index as u64 * ACTOR_STRIDE;
    (ACTOR_ID + offset, LOG_STD_ID + offset)
}

/// A trainable parameter with a fixed id.
pub(crate) fn param<const D: usize>(
    id: u64,
    data: TensorData,
    device: &Device,
) -> Param<Tensor<D>> {
    let (_, value, mapper) = Param::<Tensor<D>>::from_data(data, device).consume();
    Param::from_mapped_value(ParamId::from(id), value, mapper)
}

pub(crate) fn layer_sizes(input: usize, hidden: &[usize], output: usize) -> Vec<usize> {
    std::iter::once(input)
        .chain(hidden.iter().copied())
        .chain(std::iter::once(output))
        .collect()
}

/// A tensor's values, row-major.
pub fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("float tensor converts to f32")
}

/// A `[rows, cols]` matrix with orthonormal rows or columns (whichever are fewer), times `gain`
/// (Saxe et al.; Gram-Schmidt on a Gaussian matrix).
pub fn orthogonal_matrix(rows: usize, cols: usize, gain: f32, rng: &mut ChaCha8Rng) -> Vec<f32> {
    // Orthonormalise the `k` short vectors of length `len`, then lay them out.
    let (k, len) = if rows <= cols {
        (rows, cols)
    } else {
        (cols, rows)
    };
    let mut vecs: Vec<Vec<f64>> = Vec::with_capacity(k);
    while vecs.len() < k {
        let mut v: Vec<f64> = (0..len)
            .map(|_| rng.sample::<f64, _>(StandardNormal))
            .collect();
        for u in &vecs {
            let dot: f64 = v.iter().zip(u).map(|(a, b)| a * b).sum();
            v.iter_mut().zip(u).for_each(|(a, b)| *a -= dot * b);
        }
        let norm = v.iter().map(|a| a * a).sum::<f64>().sqrt();
        if norm > 1e-6 {
            v.iter_mut().for_each(|a| *a /= norm);
            vecs.push(v);
        }
    }
    let mut out = vec![0.0; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            let value = if rows <= cols { vecs[r][c] } else { vecs[c][r] };
            out[r * cols + c] = value as f32 * gain;
        }
    }
    out
}

/// A seeded generator for network initialisation.
pub fn init_rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed ^ 0x6863_7377_6172_6d00)
}
