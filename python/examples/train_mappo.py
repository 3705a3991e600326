"""A small MAPPO in PyTorch on hcswarm's batched environment, exported to ONNX, imported
into a bundle and ready for the robots.

Run with (PyTorch is not a dependency of hcswarm; install it beside the package):

    pip install ./python torch onnx onnxruntime
    python python/examples/train_mappo.py --task rendezvous --agents 3 --out runs/torch-rdv3
    cargo run -p hcswarm -- demo --task rendezvous --bundle runs/torch-rdv3/bundle

Shared actor (observation -> 64 -> 64 -> mean, tanh), a learned log standard deviation, a
critic on the global state, GAE and PPO's clipped objective. It prints the training success
and the time, then the import's parity figure.
"""

import argparse
import pathlib
import time

import numpy as np
import torch
from torch import nn

import hcswarm


def mlp(inputs, outputs):
    return nn.Sequential(
        nn.Linear(inputs, 64), nn.Tanh(), nn.Linear(64, 64), nn.Tanh(), nn.Linear(64, outputs)
    )


class Actor(nn.Module):
    def __init__(self, obs_dim):
        super().__init__()
        self.net = mlp(obs_dim, 2)
        self.log_std = nn.Parameter(torch.full((2,), -0.5))

    def forward(self, obs):
        """The deterministic action the robots run: tanh of the mean."""
        return torch.tanh(self.net(obs))

    def dist(self, obs):
        return torch.distributions.Normal(self.net(obs), self.log_std.exp())


def train(args):
    torch.manual_seed(args.seed)
    env = hcswarm.BatchedEnv(args.task, args.agents, num_envs=args.envs, seed=args.seed)
    b, n, d, s = env.num_envs, env.agents, env.obs_dim, env.state_dim
    actor, critic = Actor(d), mlp(s, 1)
    optim = torch.optim.Adam([*actor.parameters(), *critic.parameters()], lr=3e-4)
    obs = torch.from_numpy(env.reset(args.seed))
    state = torch.from_numpy(env.state())
    started, successes, episodes = time.time(), 0, 0
    for update in range(args.updates):
        buf = {k: [] for k in ("obs", "state", "act", "logp", "rew", "done", "value")}
        for _ in range(args.steps):
            with torch.no_grad():
                dist = actor.dist(obs)
                raw = dist.sample()
                value = critic(state).squeeze(-1)
            action = torch.tanh(raw).numpy().astype(np.float32)
            next_obs, rewards, terminated, truncated, info = env.step(action)
            buf["obs"].append(obs)
            buf["state"].append(state)
            buf["act"].append(raw)
            buf["logp"].append(dist.log_prob(raw).sum(-1))
            buf["rew"].append(torch.from_numpy(rewards[:, 0].copy()))
            buf["done"].append(torch.from_numpy((terminated | truncated).astype(np.float32)))
            buf["value"].append(value)
            successes += int(info["episode_success"].sum())
            episodes += int(info["episode_done"].sum())
            obs, state = torch.from_numpy(next_obs), torch.from_numpy(env.state())
        with torch.no_grad():
            last = critic(state).squeeze(-1)
        adv, gae = [], torch.zeros(b)
        for t in reversed(range(args.steps)):
            nxt = last if t == args.steps - 1 else buf["value"][t + 1]
            not_done = 1.0 - buf["done"][t]
            delta = buf["rew"][t] + args.gamma * nxt * not_done - buf["value"][t]
            gae = delta + args.gamma * args.lam * not_done * gae
            adv.append(gae)
        adv = torch.stack(adv[::-1])
        ret = adv + torch.stack(buf["value"])
        flat = lambda k: torch.stack(buf[k]).flatten(0, 1)  # noqa: E731
        o, st, a, lp = flat("obs"), flat("state"), flat("act"), flat("logp")
        adv_r, ret_r = adv.flatten(), ret.flatten()
        adv_r = (adv_r - adv_r.mean()) / (adv_r.std() + 1e-8)
        for _ in range(args.epochs):
            for idx in torch.randperm(len(adv_r)).chunk(2):
                dist = actor.dist(o[idx])
                ratio = (dist.log_prob(a[idx]).sum(-1) - lp[idx]).exp()
                a_i = adv_r[idx].unsqueeze(-1)
                policy = -torch.min(ratio * a_i, ratio.clamp(0.8, 1.2) * a_i).mean()
                value = (critic(st[idx]).squeeze(-1) - ret_r[idx]).pow(2).mean()
                entropy = dist.entropy().sum(-1).mean()
                optim.zero_grad()
                (policy + 0.5 * value - 0.005 * entropy).backward()
                nn.utils.clip_grad_norm_([*actor.parameters(), *critic.parameters()], 0.5)
                optim.step()
        if (update + 1) % 10 == 0:
            rate = successes / max(episodes, 1)
            print(f"update {update + 1}: {episodes} episodes, success {rate:.2f}, {time.time() - started:.0f} s")
            successes = episodes = 0
    return actor, d


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--task", default="rendezvous")
    p.add_argument("--agents", type=int, default=3)
    p.add_argument("--envs", type=int, default=64)
    p.add_argument("--steps", type=int, default=64)
    p.add_argument("--updates", type=int, default=150)
    p.add_argument("--epochs", type=int, default=5)
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--lam", type=float, default=0.95)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", default="runs/torch-mappo")
    args = p.parse_args()
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    actor, d = train(args)
    onnx_path = out / "actor.onnx"
    torch.onnx.export(
        actor.eval(), torch.zeros(1, d), onnx_path, opset_version=17, dynamo=False,
        input_names=["obs"], output_names=["action"],
        dynamic_axes={"obs": {0: "batch"}, "action": {0: "batch"}},
    )
    name = f"torch-{args.task}-{args.agents}"
    hcswarm.import_bundle(onnx_path, out / "bundle", args.task, name, agents=args.agents)
    print(f"bundle in {out / 'bundle'}: cargo run -p hcswarm -- demo --task {args.task} --bundle {out / 'bundle'}")


if __name__ == "__main__":
    main()
