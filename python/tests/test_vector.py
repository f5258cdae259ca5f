"""The vector environment: a gymnasium VectorEnv whose sub-environments step on Rust threads,
with the single environment's numbers and next-step autoreset."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, VectorEnv

import fidvr


def single_episode(scenario):
    env = fidvr.FidvrEnv(scenario)
    obs, _ = env.reset()
    out = [(obs, 0.0)]
    while True:
        obs, reward, terminated, truncated, _ = env.step(np.ones(46))
        out.append((obs, reward))
        if terminated or truncated:
            return out


def test_is_a_vector_env_with_batched_spaces():
    venv = fidvr.FidvrVectorEnv(2, num_threads=2)
    assert isinstance(venv, VectorEnv)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert venv.num_envs == 2 and venv.num_threads == 2
    assert venv.single_observation_space.shape == (154,)
    assert venv.observation_space.shape == (2, 154) and venv.action_space.shape == (2, 46)
    assert venv.action_space.dtype == np.float64
    assert len(venv.observation_names) == 154 and len(venv.action_buses) == 46


@pytest.mark.parametrize("threads", [1, 2])
def test_same_numbers_as_the_single_environment_and_next_step_autoreset(threads):
    scenarios = ["train/pf1/bus3", "test/pf1/bus87"]
    venv = fidvr.FidvrVectorEnv(2, scenario=scenarios, num_threads=threads)
    refs = [single_episode(s) for s in scenarios]
    obs, info = venv.reset(seed=0)
    assert list(info["scenario"]) == scenarios
    for i in range(2):
        np.testing.assert_array_equal(obs[i], refs[i][0][0])
    longest = max(len(r) for r in refs)
    for k in range(1, longest + 1):
        obs, rewards, terminated, truncated, info = venv.step(np.ones((2, 46)))
        for i, ref in enumerate(refs):
            if k < len(ref):
                np.testing.assert_array_equal(obs[i], ref[k][0])
                assert rewards[i] == ref[k][1]
                assert terminated[i] == (k == len(ref) - 1)
            elif k == len(ref):
                # The step after the end resets: first observation, reward 0, flagged.
                np.testing.assert_array_equal(obs[i], ref[0][0])
                assert rewards[i] == 0.0 and info["reset"][i] and not terminated[i]
                assert info["time"][i] == 0.0
    assert set(info) >= {"time", "_time", "shed_mw", "remaining_load_mw", "failed", "end", "scenario"}
    assert info["shed_mw"].shape == (2, 46)


def test_sets_are_sampled_per_sub_environment_with_the_seed():
    venv = fidvr.FidvrVectorEnv(3, scenario="test", num_threads=2)
    a = list(venv.reset(seed=5)[1]["scenario"])
    b = list(venv.reset(seed=5)[1]["scenario"])
    assert a == b and all(s in fidvr.scenario_ids("test") for s in a)
    # Each sub-environment draws as a FidvrEnv seeded with seed + i would.
    singles = [fidvr.FidvrEnv("test").reset(seed=5 + i)[1]["scenario"] for i in range(3)]
    assert a == singles


def test_reset_mask_and_scenario_option():
    venv = fidvr.FidvrVectorEnv(2, scenario="train/pf1/bus3", num_threads=2)
    venv.reset(seed=0)
    venv.step(np.ones((2, 46)))
    obs, info = venv.reset(options={"reset_mask": np.array([False, True]), "scenario": "train/pf2/bus5"})
    assert venv.scenario_ids == ["train/pf1/bus3", "train/pf2/bus5"]
    assert list(info["_scenario"]) == [False, True]
    _, _, _, _, info = venv.step(np.ones((2, 46)))
    assert info["time"][0] == pytest.approx(0.2) and info["time"][1] == pytest.approx(0.1)


def test_make_vec_uses_the_vector_entry_point():
    venv = gymnasium.make_vec("fidvr/FIDVR-v0", num_envs=2, vectorization_mode="vector_entry_point", scenario="train")
    assert isinstance(venv.unwrapped, fidvr.FidvrVectorEnv)
    obs, _ = venv.reset(seed=1)
    assert obs.shape == (2, 154)
    venv.close()
