"""PettingZoo's own checks of the parallel environment, for every task."""

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

import hcswarm

TASKS = ["navigation", "rendezvous", "predator-prey"]


@pytest.mark.parametrize("task", TASKS)
def test_the_parallel_api(task):
    parallel_api_test(hcswarm.parallel_env(task=task, agents=3, seed=1), num_cycles=200)


@pytest.mark.parametrize("task", TASKS)
def test_the_same_seed_gives_the_same_episode(task):
    parallel_seed_test(lambda: hcswarm.parallel_env(task=task, agents=3), num_cycles=200)


def test_agents_are_the_runtimes_robot_ids_and_the_team_ends_together():
    env = hcswarm.parallel_env(task="rendezvous", agents=4, seed=3, max_cycles=5)
    obs, infos = env.reset(seed=3)
    assert env.possible_agents == ["robot-0", "robot-1", "robot-2", "robot-3"]
    assert set(obs) == set(env.possible_agents) and set(infos) == set(env.possible_agents)
    assert obs["robot-0"].dtype == np.float32
    assert obs["robot-0"].shape == env.observation_space("robot-0").shape
    assert env.observation_space("robot-1") is env.observation_space("robot-1")
    for _ in range(5):
        obs, rewards, terms, truncs, infos = env.step(
            {a: np.zeros(2, np.float32) for a in env.agents}
        )
    assert len(set(rewards.values())) == 1, "the team shares its reward"
    assert all(truncs.values()) and env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_render_draws_the_arena():
    env = hcswarm.parallel_env(task="navigation", agents=3, seed=1, render_mode="rgb_array")
    env.reset(seed=1)
    frame = env.render()
    assert frame.shape == (360, 360, 3) and frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 3, "robots and obstacles drawn"
