"""The batched environment: shapes, bad input refused whole, the filter in the loop."""

import numpy as np
import pytest

import hcswarm


def make(**kw):
    args = dict(task="navigation", agents=5, num_envs=4, seed=7)
    args.update(kw)
    return hcswarm.BatchedEnv(**args)


def test_arrays_have_the_documented_shapes():
    env = make()
    obs = env.reset(7)
    assert obs.shape == (4, 5, env.obs_dim) and obs.dtype == np.float32
    assert env.obs_dim == hcswarm.observation_size("navigation")
    actions = np.zeros((4, 5, 2), np.float32)
    obs, rewards, terminated, truncated, info = env.step(actions)
    assert obs.shape == (4, 5, env.obs_dim)
    assert rewards.shape == (4, 5) and rewards.dtype == np.float32
    assert terminated.shape == truncated.shape == (4,) and terminated.dtype == np.bool_
    assert info["final_obs"].shape == obs.shape
    assert info["episode_done"].shape == (4,)
    assert env.state().shape == (4, env.state_dim)


@pytest.mark.parametrize(
    "bad, message",
    [
        (np.zeros((4, 5, 2), np.float64), "float32"),
        (np.zeros((4, 5, 3), np.float32), "shape"),
        (np.zeros((5, 2), np.float32), "shape"),
        ([[[0.0, 0.0]] * 5] * 4, "numpy.ndarray"),
    ],
)
def test_bad_actions_are_a_value_error_naming_the_problem(bad, message):
    env = make()
    with pytest.raises(ValueError, match=message):
        env.step(bad)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_a_non_finite_action_is_refused_and_changes_nothing(value):
    env, twin = make(), make()
    env.reset(7)
    twin.reset(7)
    bad = np.zeros((4, 5, 2), np.float32)
    bad[2, 3, 1] = value
    with pytest.raises(ValueError, match=r"actions\[2, 3, 1\]"):
        env.step(bad)
    # The refused step moved nothing: both go on identically.
    good = np.full((4, 5, 2), 0.5, np.float32)
    a, b = env.step(good), twin.step(good)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(env.state(), twin.state())


def test_an_episode_that_ends_reports_its_statistics_and_restarts():
    env = hcswarm.BatchedEnv("rendezvous", 3, num_envs=2, seed=1)
    ended = None
    for _ in range(2000):
        obs, rewards, terminated, truncated, info = env.step(np.zeros((2, 3, 2), np.float32))
        if info["episode_done"].any():
            ended = info
            break
    assert ended is not None, "still robots end by the limit"
    e = int(np.flatnonzero(ended["episode_done"])[0])
    assert ended["episode_steps"][e] > 0
    assert not np.array_equal(ended["final_obs"][e], obs[e]), "the next episode began"


def test_the_filter_in_the_loop_counts_what_it_did():
    env = make(safety=True)
    assert env.safety and make().filter_counts() is None
    for _ in range(20):
        env.step(np.ones((4, 5, 2), np.float32))
    counts = env.filter_counts()
    assert counts["ticks"] == 20 * 4 * 5
    assert counts["interventions"] >= 0


def test_an_unknown_task_names_the_known_ones():
    with pytest.raises(ValueError, match="navigation"):
        hcswarm.BatchedEnv("herding", 3)
