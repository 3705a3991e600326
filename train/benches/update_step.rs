//! One Adam step of an MLP on a batch (forward + backward + update), and one whole PPO
//! gradient step of MAPPO as the trainer takes it (actor + critic, the trainer's loss pieces and
//! gradient shards), to compare burn's CPU backend with PyTorch (`benches/torch_update_step.py`,
//! same shapes: its `adam_step` and `ppo_step`). `HCSWARM_BENCH_ITERS` sets the timed
//! iterations (default 40).

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use hcswarm_bundle::onnx::Activation;
use hcswarm_train::nets::{Actor, Critic, MlpNet, init_rng};
use hcswarm_train::ppo::{
    add_grads, clip_global_norm, entropy, graph_copy, log_prob, matrix, shard_count, sharded,
    surrogate, value_loss,
};
use std::time::Instant;

/// The allocator the `hcswarm` binary trains with.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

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

/// One PPO-clip gradient step of MAPPO on a minibatch of `env_steps` environment steps of
/// `agents` robots, the gradient on `threads` threads (torch_update_step.py's `ppo_step`),
/// in shards of at most `SHARD_ROWS` robot-rows when `cache_sized`, else one per thread.
fn ppo_step(
    obs_dim: usize,
    state_dim: usize,
    agents: usize,
    env_steps: usize,
    threads: usize,
    cache_sized: bool,
    iters: usize,
) -> f64 {
    let device = Device::flex().autodiff();
    let mut rng = init_rng(2);
    let mut actor = Some(Actor::new(
        obs_dim,
        &[64, 64],
        Activation::Relu,
        -0.5,
        0,
        &mut rng,
        &device,
    ));
    let mut critic = Some(Critic::new(
        state_dim,
        &[64, 64],
        Activation::Relu,
        &mut rng,
        &device,
    ));
    let (mut a_opt, mut c_opt) = (AdamConfig::new().init(), AdamConfig::new().init());
    let rows = env_steps * agents;
    let data = |n: usize, seed: usize| -> Vec<f32> {
        (0..n)
            .map(|i| (((i * 37 + seed * 11) % 101) as f32 / 50.0) - 1.0)
            .collect()
    };
    let (obs, act, old_lp, adv) = (
        data(rows * obs_dim, 1),
        data(rows * 2, 2),
        data(rows, 3),
        data(rows, 4),
    );
    let (state, old_v, ret) = (
        data(env_steps * state_dim, 5),
        data(env_steps, 6),
        data(env_steps, 7),
    );
    time_ms(iters, || {
        let (a, c) = (actor.take().unwrap(), critic.take().unwrap());
        let shards = if cache_sized {
            shard_count(env_steps, agents, threads)
        } else {
            threads
        };
        let results = sharded(env_steps, shards, threads, |range| {
            let weight = range.len() as f32 / env_steps as f32;
            let (ac, cc) = (graph_copy(&a), graph_copy(&c));
            let (m, r) = (range.len(), range.len() * agents);
            let rows_of = |v: &[f32], per: usize| v[range.start * per..range.end * per].to_vec();
            let mean = ac.act(matrix(
                &rows_of(&obs, agents * obs_dim),
                r,
                obs_dim,
                &device,
            ));
            let lp = log_prob(
                &ac,
                None,
                mean,
                matrix(&rows_of(&act, agents * 2), r, 2, &device),
            );
            let (surr, _, _) = surrogate(
                lp,
                matrix(&rows_of(&old_lp, agents), r, 1, &device),
                matrix(&rows_of(&adv, agents), r, 1, &device),
                0.2,
            );
            let values =
                cc.value
                    .forward(matrix(&rows_of(&state, state_dim), m, state_dim, &device));
            let vl = value_loss(
                values,
                matrix(&rows_of(&old_v, 1), m, 1, &device),
                matrix(&rows_of(&ret, 1), m, 1, &device),
                0.2,
                10.0,
            );
            let loss = (surr.mean().neg() - entropy(&ac, None) * 0.005 + vl) * weight;
            let mut grads = loss.backward();
            (
                GradientsParams::from_module(&mut grads, &ac),
                GradientsParams::from_module(&mut grads, &cc),
            )
        });
        let (mut ga, mut gc) = (GradientsParams::new(), GradientsParams::new());
        for (x, y) in results {
            add_grads(&a, &mut ga, x);
            add_grads(&c, &mut gc, y);
        }
        let na = clip_global_norm(&a, &mut ga, 10.0);
        let nc = clip_global_norm(&c, &mut gc, 10.0);
        let _ = Tensor::cat(vec![na, nc], 0).into_data();
        actor = Some(a_opt.step(7e-4, a, ga));
        critic = Some(c_opt.step(7e-4, c, gc));
    })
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
    for agents in [3, 5, 10] {
        let state_dim = 6 * agents + 1;
        for (threads, cache_sized) in [(1, false), (1, true), (2, false), (2, true)] {
            let ms = ppo_step(26, state_dim, agents, 2048, threads, cache_sized, iters);
            let shards = if cache_sized {
                "cache-sized shards"
            } else {
                "one shard per thread"
            };
            println!(
                "PPO step rendezvous N={agents} minibatch 2048 env-steps, {threads} thread(s), {shards}: {ms:.2} ms"
            );
        }
    }
}
