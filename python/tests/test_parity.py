"""The Python package steps the Rust environment: the same seed and actions give the
trajectory the Rust `BatchedEnv` gives (tests/tests/python_parity.rs writes and checks
data/parity.json), step by step and to the bit."""

import json
import pathlib

import numpy as np

import hcswarm

GOLDEN = json.loads((pathlib.Path(__file__).parent / "data" / "parity.json").read_text())


def f32(values):
    return np.asarray(values, dtype=np.float32)


def test_every_step_matches_the_rust_environment():
    g = GOLDEN
    env = hcswarm.BatchedEnv(
        g["task"], g["agents"], num_envs=g["num_envs"], seed=g["seed"], safety=g["safety"]
    )
    shape = (g["num_envs"], g["agents"], env.obs_dim)
    np.testing.assert_array_equal(env.observations(), f32(g["steps"][0]["obs"]).reshape(shape))
    for t, step in enumerate(g["steps"][1:], start=1):
        actions = f32(step["actions"]).reshape(g["num_envs"], g["agents"], 2)
        obs, rewards, terminated, truncated, _ = env.step(actions)
        np.testing.assert_array_equal(obs, f32(step["obs"]).reshape(shape), err_msg=f"step {t}")
        np.testing.assert_array_equal(rewards[:, 0], f32(step["rewards"]), err_msg=f"step {t}")
        assert terminated.tolist() == step["terminated"] and truncated.tolist() == step["truncated"]


def test_the_pettingzoo_environment_is_the_batched_one_at_batch_one():
    env = hcswarm.parallel_env(task="rendezvous", agents=3)
    batched = hcswarm.BatchedEnv("rendezvous", 3, num_envs=1, seed=9)
    obs, _ = env.reset(seed=9)
    expected = batched.observations()
    rng = np.random.default_rng(2)
    for _ in range(50):
        for i, a in enumerate(env.possible_agents):
            np.testing.assert_array_equal(obs[a], expected[0, i])
        actions = rng.uniform(-1, 1, size=(1, 3, 2)).astype(np.float32)
        obs, *_ = env.step({a: actions[0, i] for i, a in enumerate(env.possible_agents)})
        expected, *_ = batched.step(actions)
