"""The simulator as a PettingZoo `ParallelEnv` (one environment of N robots)."""

from __future__ import annotations

import functools

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from hcswarm._hcswarm import BatchedEnv


class HcswarmParallelEnv(ParallelEnv):
    """One environment of `task` with `agents` robots, over `hcswarm.BatchedEnv`.

    Every robot observes its own egocentric observation (the encoder the robots run) and
    acts with a planar velocity in [-1, 1]^2; the team shares one reward. The task ends for
    every robot at once: completed (terminated) or at the episode limit (truncated), after
    which `agents` is empty until the next `reset`.
    """

    metadata = {"name": "hcswarm_v0", "render_modes": ["rgb_array"], "is_parallelizable": True}

    def __init__(
        self,
        task: str = "navigation",
        agents: int = 3,
        seed: int | None = None,
        safety: bool = False,
        render_mode: str | None = None,
        max_cycles: int | None = None,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self._task = task
        self._n = agents
        self._safety = safety
        self._seed = 0 if seed is None else int(seed)
        self._env = BatchedEnv(task, agents, num_envs=1, seed=self._seed, safety=safety)
        self.possible_agents = [f"robot-{i}" for i in range(agents)]
        self.agents: list[str] = []
        # The task's own limit truncates; max_cycles (PettingZoo's convention) can cut sooner.
        self.max_cycles = max_cycles
        self._steps = 0
        self._mid_episode = False
        self._obs_space = spaces.Box(
            low=-np.inf, high=np.inf, shape=(self._env.obs_dim,), dtype=np.float32
        )
        self._act_space = spaces.Box(low=-1.0, high=1.0, shape=(2,), dtype=np.float32)
        self.state_space = spaces.Box(
            low=-np.inf, high=np.inf, shape=(self._env.state_dim,), dtype=np.float32
        )

    @functools.lru_cache(maxsize=None)
    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_space

    @functools.lru_cache(maxsize=None)
    def action_space(self, agent: str) -> spaces.Box:
        return self._act_space

    def reset(self, seed: int | None = None, options: dict | None = None):
        """A new episode: from `seed` when given (the same seed, the same starts), else
        the environment's next one."""
        if seed is not None:
            self._seed = int(seed)
            obs = self._env.reset(self._seed)
        elif self._mid_episode:
            # Cut by max_cycles (or never finished): start the next episode.
            obs = self._env.restart()
        else:
            # The simulator already started the next episode when the last one ended.
            obs = self._env.observations()
        self._mid_episode = True
        self.agents = list(self.possible_agents)
        self._steps = 0
        observations = {a: obs[0, i] for i, a in enumerate(self.agents)}
        infos = {a: {} for a in self.agents}
        return observations, infos

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("the episode is over: call reset()")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for {missing}")
        batch = np.stack(
            [np.asarray(actions[a], dtype=np.float32).reshape(2) for a in self.agents]
        )[None]
        obs, rewards, terminated, truncated, info = self._env.step(batch)
        self._steps += 1
        done = bool(terminated[0] or truncated[0])
        cut = self.max_cycles is not None and self._steps >= self.max_cycles
        seen = info["final_obs"] if done else obs
        observations = {a: seen[0, i] for i, a in enumerate(self.agents)}
        reward = {a: float(rewards[0, i]) for i, a in enumerate(self.agents)}
        terminations = {a: bool(terminated[0]) for a in self.agents}
        truncations = {a: bool(truncated[0]) or (cut and not done) for a in self.agents}
        infos = {a: {} for a in self.agents}
        if done:
            stats = {
                k: info[k][0].item()
                for k in (
                    "episode_steps",
                    "episode_success",
                    "episode_return",
                    "episode_collisions",
                    "episode_distance_per_robot",
                )
            }
            infos = {a: dict(stats) for a in self.agents}
        if done:
            self._mid_episode = False
        if done or cut:
            self.agents = []
        return observations, reward, terminations, truncations, infos

    def state(self) -> np.ndarray:
        """The global state a centralised critic reads."""
        return self._env.state()[0]

    def render(self):
        if self.render_mode == "rgb_array":
            return self._env.render(0)
        return None

    def close(self):
        pass


def parallel_env(**kwargs) -> HcswarmParallelEnv:
    """`HcswarmParallelEnv(task=..., agents=..., seed=..., safety=..., render_mode=..., max_cycles=...)`."""
    return HcswarmParallelEnv(**kwargs)
