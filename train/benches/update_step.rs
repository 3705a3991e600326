//! One Adam step of an MLP on a batch (forward + backward + update), to compare burn's CPU
//! backend with PyTorch (`benches/torch_update_step.py`, same shapes) and to see which part
//! costs what. `HCSWARM_BENCH_ITERS` sets the timed iterations (default 40).

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use hcswarm_bundle::onnx::Activation;
use hcswarm_train::nets::{MlpNet, init_rng};
use std::time::Instant;

fn time_ms(iters: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..3 {
        f();
    }
    let start = Instant::now();
    for _ in 0..iters {
        f();
    }
    start.elapsed().as_secs_f64() * 1e3 / iters as f64
}

fn bench(activation: Activation, batch: usize, sizes: &[usize], iters: usize) {
    let device = Device::flex().autodiff();
    let mut rng = init_rng(1);
    let mut net = Some(MlpNet::new(
        sizes, activation, false, 1.0, 0, &mut rng, &device,
    ));
    let mut optim = AdamConfig::new().init();
    let (inp, out) = (sizes[0], *sizes.last().unwrap());
    let input: Vec<f32> = (0..batch * inp)
        .map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0)
        .collect();
    let target: Vec<f32> = (0..batch * out)
        .map(|i| ((i * 13 % 7) as f32 / 3.5) - 1.0)
        .collect();
    let x = || Tensor::<2>::from_data(TensorData::new(input.clone(), [batch, inp]), &device);
    let y = || Tensor::<2>::from_data(TensorData::new(target.clone(), [batch, out]), &device);
    let fwd = time_ms(iters, || {
        let n = net.as_ref().unwrap();
        let loss = (n.forward(x()) - y()).powi_scalar(2).mean();
        let _ = loss.into_data();
    });
    let fwd_bwd = time_ms(iters, || {
        let n = net.as_ref().unwrap();
        let loss = (n.forward(x()) - y()).powi_scalar(2).mean();
        let _ = GradientsParams::from_grads(loss.backward(), n);
    });
    let full = time_ms(iters, || {
        let n = net.take().unwrap();
        let loss = (n.forward(x()) - y()).powi_scalar(2).mean();
        let grads = GradientsParams::from_grads(loss.backward(), &n);
        net = Some(optim.step(1e-3, n, grads));
    });
    let _ = net.as_ref().unwrap().valid();
    println!(
        "{activation:?} {sizes:?} batch {batch}: forward {fwd:.2} ms, forward+backward {fwd_bwd:.2} ms, Adam step {full:.2} ms"
    );
}

fn main() {
    let iters = std::env::var("HCSWARM_BENCH_ITERS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(40);
    for activation in [Activation::Relu, Activation::Tanh] {
        bench(activation, 4096, &[40, 64, 64, 2], iters);
    }
    for batch in [1024, 2048, 8192] {
        bench(Activation::Relu, batch, &[40, 64, 64, 2], iters);
    }
}
