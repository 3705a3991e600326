//! One Adam step of an MLP on a batch (forward + backward + update), to compare burn's CPU
//! backend with PyTorch (`benches/torch_update_step.py`) on the same shapes.

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use hcswarm_bundle::onnx::Activation;
use hcswarm_train::nets::{MlpNet, init_rng};
use std::time::Instant;

fn bench(activation: Activation, batch: usize, sizes: &[usize]) {
    let device = Device::flex().autodiff();
    let mut rng = init_rng(1);
    let mut net = MlpNet::new(sizes, activation, false, 1.0, 0, &mut rng, &device);
    let mut optim = AdamConfig::new().init();
    let input: Vec<f32> = (0..batch * sizes[0])
        .map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0)
        .collect();
    let target: Vec<f32> = (0..batch * sizes[sizes.len() - 1])
        .map(|i| ((i * 13 % 7) as f32 / 3.5) - 1.0)
        .collect();
    let out = *sizes.last().unwrap();
    let mut step = |net: MlpNet| {
        let x = Tensor::<2>::from_data(TensorData::new(input.clone(), [batch, sizes[0]]), &device);
        let y = Tensor::<2>::from_data(TensorData::new(target.clone(), [batch, out]), &device);
        let loss = (net.forward(x) - y).powi_scalar(2).mean();
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        optim.step(1e-3, net, grads)
    };
    for _ in 0..5 {
        net = step(net);
    }
    let iters = 40;
    let start = Instant::now();
    for _ in 0..iters {
        net = step(net);
    }
    let _ = net.valid();
    let ms = start.elapsed().as_secs_f64() * 1e3 / iters as f64;
    println!(
        "{:?} sizes {:?} batch {batch}: {ms:.2} ms per Adam step",
        activation, sizes
    );
}

fn main() {
    for activation in [Activation::Relu, Activation::Tanh] {
        bench(activation, 4096, &[40, 64, 64, 2]);
    }
}
