"""PyTorch MAPPO on VMAS: the end-to-end reference for train/benches/trainer_throughput.rs.

Not needed to build or test hcswarm. What a MARL team would otherwise run: MAPPO in PyTorch on
VMAS's vectorised simulator, on the CPU, in the shape hcswarm's trainer uses by default: 64
environments x 64 steps per update, 5 PPO epochs x 2 minibatches, a shared Gaussian actor and a
centralised critic (on the agents' observations concatenated), MLPs of 64-64 with ReLU, Adam,
GAE(0.995, 0.95), clip 0.2.

    python3 -m venv /var/tmp/torch-ref && /var/tmp/torch-ref/bin/pip install torch vmas
    /var/tmp/torch-ref/bin/python train/benches/torch_mappo_vmas.py [scenario] [agents] [updates] [threads]

Defaults: navigation, 5 agents, 6 updates, 2 threads. It prints agent-steps/s per update
(environment steps times agents over the update's wall time, rollout included) and their mean
from the second update on (the first pays for warm-up), the figure
`cargo bench -p hcswarm-train --bench trainer_throughput` prints for hcswarm.
"""
import sys
import time

import torch
import vmas

ENVS, STEPS, EPOCHS, MINIBATCHES = 64, 64, 5, 2
GAMMA, LAMBDA, CLIP, LR = 0.995, 0.95, 0.2, 7e-4
HIDDEN = 64


def mlp(inputs, outputs):
    return torch.nn.Sequential(
        torch.nn.Linear(inputs, HIDDEN),
        torch.nn.ReLU(),
        torch.nn.Linear(HIDDEN, HIDDEN),
        torch.nn.ReLU(),
        torch.nn.Linear(HIDDEN, outputs),
    )


class Policy(torch.nn.Module):
    """A Gaussian actor shared by the agents, with a state-independent log-std."""

    def __init__(self, obs_dim, act_dim):
        super().__init__()
        self.mean = mlp(obs_dim, act_dim)
        self.log_std = torch.nn.Parameter(torch.full((act_dim,), -0.5))

    def dist(self, obs):
        return torch.distributions.Normal(self.mean(obs), self.log_std.exp())


def gae(rewards, values, last_value, dones):
    """Advantages and returns over [STEPS, ENVS] (rewards and values per environment)."""
    advantages = torch.zeros_like(rewards)
    running = torch.zeros(rewards.shape[1])
    for t in reversed(range(rewards.shape[0])):
        next_value = last_value if t == rewards.shape[0] - 1 else values[t + 1]
        alive = 1.0 - dones[t]
        delta = rewards[t] + GAMMA * next_value * alive - values[t]
        running = delta + GAMMA * LAMBDA * alive * running
        advantages[t] = running
    return advantages, advantages + values


def main():
    scenario = sys.argv[1] if len(sys.argv) > 1 else "navigation"
    agents = int(sys.argv[2]) if len(sys.argv) > 2 else 5
    updates = int(sys.argv[3]) if len(sys.argv) > 3 else 6
    threads = int(sys.argv[4]) if len(sys.argv) > 4 else 2
    torch.set_num_threads(threads)
    torch.manual_seed(1)
    env = vmas.make_env(
        scenario=scenario,
        num_envs=ENVS,
        device="cpu",
        continuous_actions=True,
        seed=1,
        n_agents=agents,
    )
    obs = torch.stack(env.reset(), dim=1)  # [ENVS, agents, obs_dim]
    obs_dim = obs.shape[-1]
    act_dim = env.action_space[0].shape[0]
    policy = Policy(obs_dim, act_dim)
    critic = mlp(agents * obs_dim, 1)
    optimiser = torch.optim.Adam(list(policy.parameters()) + list(critic.parameters()), lr=LR)
    rates = []
    for update in range(updates):
        start = time.perf_counter()
        buf_obs = torch.zeros(STEPS, ENVS, agents, obs_dim)
        buf_act = torch.zeros(STEPS, ENVS, agents, act_dim)
        buf_logp = torch.zeros(STEPS, ENVS, agents)
        buf_rew = torch.zeros(STEPS, ENVS)
        buf_done = torch.zeros(STEPS, ENVS)
        buf_val = torch.zeros(STEPS, ENVS)
        with torch.no_grad():
            for t in range(STEPS):
                dist = policy.dist(obs)
                action = dist.sample()
                buf_obs[t], buf_act[t] = obs, action
                buf_logp[t] = dist.log_prob(action).sum(-1)
                buf_val[t] = critic(obs.reshape(ENVS, -1)).squeeze(-1)
                next_obs, rewards, dones, _ = env.step(list(action.clamp(-1, 1).unbind(1)))
                buf_rew[t] = torch.stack(rewards, dim=1).mean(1)
                buf_done[t] = dones.float()
                for e in torch.nonzero(dones).flatten().tolist():
                    for agent, agent_obs in enumerate(env.reset_at(e)):
                        next_obs[agent][e] = agent_obs[e]
                obs = torch.stack(next_obs, dim=1)
            last = critic(obs.reshape(ENVS, -1)).squeeze(-1)
        advantages, returns = gae(buf_rew, buf_val, last, buf_done)
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        flat = STEPS * ENVS
        b_obs = buf_obs.reshape(flat, agents, obs_dim)
        b_act = buf_act.reshape(flat, agents, act_dim)
        b_logp = buf_logp.reshape(flat, agents)
        b_adv = advantages.reshape(flat, 1)
        b_ret = returns.reshape(flat)
        for _ in range(EPOCHS):
            for idx in torch.randperm(flat).chunk(MINIBATCHES):
                dist = policy.dist(b_obs[idx])
                ratio = (dist.log_prob(b_act[idx]).sum(-1) - b_logp[idx]).exp()
                surrogate = torch.min(
                    ratio * b_adv[idx], ratio.clamp(1 - CLIP, 1 + CLIP) * b_adv[idx]
                )
                value = critic(b_obs[idx].reshape(len(idx), -1)).squeeze(-1)
                loss = (
                    -surrogate.mean()
                    - 0.001 * dist.entropy().sum(-1).mean()
                    + (value - b_ret[idx]).pow(2).mean()
                )
                optimiser.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(policy.parameters(), 10.0)
                torch.nn.utils.clip_grad_norm_(critic.parameters(), 10.0)
                optimiser.step()
        rate = flat * agents / (time.perf_counter() - start)
        rates.append(rate)
        print(f"update {update + 1}: {rate:.3e} agent-steps/s")
    steady = rates[1:] or rates
    print(
        f"torch {torch.__version__}, vmas {vmas.__version__}, {scenario}, N = {agents}, "
        f"{threads} threads: {sum(steady) / len(steady):.3e} agent-steps/s "
        f"(mean of updates 2-{len(rates)})"
    )


if __name__ == "__main__":
    main()
