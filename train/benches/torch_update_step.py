"""PyTorch reference for train/benches/update_step.rs and the trainer's PPO gradient step.

Not needed to build or test hcswarm. Run with PyTorch installed (pip install torch):
    python3 train/benches/torch_update_step.py
It prints milliseconds per step for the same shapes the Rust benchmarks use, one thread and
all threads.
"""
import math
import time

import torch


def mlp(sizes, act):
    layers = []
    for i in range(len(sizes) - 1):
        layers.append(torch.nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(act())
    return torch.nn.Sequential(*layers)


def timed(fn, iters=40):
    for _ in range(3):
        fn()
    start = time.perf_counter()
    for _ in range(iters):
        fn()
    return (time.perf_counter() - start) * 1e3 / iters


def adam_step(act, batch, sizes):
    net = mlp(sizes, act)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3, eps=1e-5)
    x = torch.randn(batch, sizes[0])
    y = torch.randn(batch, sizes[-1])

    def step():
        opt.zero_grad(set_to_none=True)
        loss = ((net(x) - y) ** 2).mean()
        loss.backward()
        opt.step()

    return timed(step)


def ppo_step(obs_dim, state_dim, agents, env_steps):
    """One PPO-clip gradient step of MAPPO as hcswarm's trainer takes it."""
    actor = mlp([obs_dim, 64, 64, 2], torch.nn.ReLU)
    critic = mlp([state_dim, 64, 64, 1], torch.nn.ReLU)
    log_std = torch.nn.Parameter(torch.full((2,), -0.5))
    a_opt = torch.optim.Adam(list(actor.parameters()) + [log_std], lr=7e-4, eps=1e-5)
    c_opt = torch.optim.Adam(critic.parameters(), lr=7e-4, eps=1e-5)
    rows = env_steps * agents
    obs, act = torch.randn(rows, obs_dim), torch.randn(rows, 2)
    old_lp, adv = torch.randn(rows, 1), torch.randn(rows, 1)
    state, old_v, ret = torch.randn(env_steps, state_dim), torch.randn(env_steps, 1), torch.randn(env_steps, 1)

    def huber(e, d=10.0):
        a = e.abs()
        q = a.clamp(max=d)
        return 0.5 * q * q + d * (a - q)

    def step():
        a_opt.zero_grad(set_to_none=True)
        c_opt.zero_grad(set_to_none=True)
        mean = torch.tanh(actor(obs))
        z = (act - mean) * torch.exp(-log_std)
        lp = (-0.5 * z * z - log_std).sum(1, keepdim=True) - math.log(2 * math.pi)
        ratio = torch.exp(lp - old_lp)
        pol = -torch.min(ratio * adv, ratio.clamp(0.8, 1.2) * adv).mean()
        ent = (log_std + 0.5 + 0.5 * math.log(2 * math.pi)).sum()
        v = critic(state)
        vc = old_v + (v - old_v).clamp(-0.2, 0.2)
        vl = torch.max(huber(ret - v), huber(ret - vc)).mean()
        (pol - 0.005 * ent + vl).backward()
        torch.nn.utils.clip_grad_norm_(list(actor.parameters()) + [log_std], 10.0)
        torch.nn.utils.clip_grad_norm_(critic.parameters(), 10.0)
        a_opt.step()
        c_opt.step()

    return timed(step)


if __name__ == "__main__":
    for threads in (1, torch.get_num_threads()):
        torch.set_num_threads(threads)
        print(f"torch {torch.__version__}, {threads} thread(s)")
        for name, act in (("relu", torch.nn.ReLU), ("tanh", torch.nn.Tanh)):
            print(f"  Adam step {name} [40, 64, 64, 2] batch 4096: {adam_step(act, 4096, [40, 64, 64, 2]):.2f} ms")
        for batch in (1024, 2048, 8192):
            print(f"  Adam step relu [40, 64, 64, 2] batch {batch}: {adam_step(torch.nn.ReLU, batch, [40, 64, 64, 2]):.2f} ms")
        for agents, obs_dim in ((3, 26), (5, 26), (10, 26)):
            state_dim = 6 * agents + 1
            print(f"  PPO step rendezvous N={agents} minibatch 2048 env-steps: {ppo_step(obs_dim, state_dim, agents, 2048):.2f} ms")
