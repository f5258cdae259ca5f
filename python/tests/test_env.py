"""The gymnasium environment: spaces, names, the checker, resets, steps and episode ends."""

from __future__ import annotations

import sys
import threading
import time
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import fidvr

from conftest import REPO

RAW = REPO / "data" / "ieee300" / "IEEE300Bus_modified_noHVDC_v2.raw"


def test_spaces_and_names(env):
    assert env.observation_space.shape == (154,) and env.observation_space.dtype == np.float64
    assert env.action_space == gymnasium.spaces.Box(-1.0, 1.0, (46,), np.float64)
    assert np.all(env.observation_space.low == 0.0)
    assert np.all(env.observation_space.high[108:] == 1.0)
    names = env.observation_names
    assert len(names) == 154 and len(env.observed_buses) == 108 and len(env.action_buses) == 46
    assert names[0] == f"v_{env.observed_buses[0]}"
    assert names[108] == f"remaining_{env.action_names[0]}"
    assert env.action_names[0] == f"{env.action_buses[0]}_loadBus"
    info = env.env_info
    assert info["observation_size"] == 154 and info["action_size"] == 46
    assert env.config_name == "rlgc" and env.control_step_s == 0.1


def test_make_registers_the_environment():
    env = gymnasium.make("fidvr/FIDVR-v0", scenario="train/pf1/bus3", env_config="rlgc")
    assert isinstance(env.unwrapped, fidvr.FidvrEnv)
    assert env.spec.max_episode_steps is None, "the environment ends its own episodes"
    obs, info = env.reset(seed=0)
    assert obs in env.observation_space and info == {"scenario": "train/pf1/bus3", "time": 0.0}


@pytest.mark.parametrize("scenario", ["train/pf1/bus3", "train"])
def test_check_env_passes_without_warnings(scenario):
    env = gymnasium.make("fidvr/FIDVR-v0", scenario=scenario, env_config="rlgc")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
        # The class itself (no spec, so no render-mode check to run).
        check_env(fidvr.FidvrEnv(scenario), skip_render_check=True)


def test_reset_picks_the_scenario(env):
    _, info = env.reset(options={"scenario": "train/pf3/bus12"})
    assert info["scenario"] == "train/pf3/bus12" and env.scenario_id == "train/pf3/bus12"
    _, info = env.reset(options={"scenario": "pf3/no-fault"})
    assert info["scenario"] == "pf3/no-fault"
    # Without options: the constructor's scenario.
    _, info = env.reset()
    assert info["scenario"] == "train/pf1/bus3"


def test_a_set_is_sampled_with_the_seed():
    env = fidvr.FidvrEnv("test")
    draws = [env.reset(seed=s)[1]["scenario"] for s in range(8)]
    assert draws == [env.reset(seed=s)[1]["scenario"] for s in range(8)]
    assert len(set(draws)) > 1 and all(d in fidvr.scenario_ids("test") for d in draws)
    # Unseeded resets go on with the generator: the same sequence after the same seed.
    env.reset(seed=3)
    a = [env.reset()[1]["scenario"] for _ in range(5)]
    env.reset(seed=3)
    assert a == [env.reset()[1]["scenario"] for _ in range(5)]
    _, info = env.reset(seed=1, options={"scenario": "train"})
    assert info["scenario"] in fidvr.scenario_ids("train")


def test_step_returns_gymnasium_types_and_info(env):
    env.reset(options={"scenario": "train/pf1/bus3"})
    obs, reward, terminated, truncated, info = env.step(np.ones(46))
    assert isinstance(obs, np.ndarray) and obs.shape == (154,) and obs.dtype == np.float64
    assert isinstance(reward, float) and terminated is False and truncated is False
    assert set(info) == {
        "time", "shed_mw", "remaining_load_mw", "failed", "diverged", "invalid_actions",
        "unconverged_network_solutions", "end",
    }
    assert info["unconverged_network_solutions"] == 0  # at rest, before the fault
    assert info["time"] == pytest.approx(0.1) and info["end"] is None and info["diverged"] is None
    assert info["shed_mw"].shape == (46,) and not info["shed_mw"].any()
    initial = info["remaining_load_mw"]
    # Shedding is refused before the fault (1.0 s) and penalized ...
    _, reward, _, _, info = env.step(-np.ones(46))
    assert reward == -100.0 and not info["shed_mw"].any()
    # ... and works after it: -1 sheds 20 % of each bus's initial load.
    for _ in range(10):
        env.step(np.ones(46))
    _, _, _, _, info = env.step(-np.ones(46))
    assert info["shed_mw"].sum() == pytest.approx(0.2 * initial)
    assert info["remaining_load_mw"] == pytest.approx(0.8 * initial)


def test_failure_terminates(env):
    ep = fidvr.run_episode(env, fidvr.NoControl(), "train/pf1/bus3")
    assert (ep.steps, ep.end, ep.failed) == (62, "failed", True)
    assert ep.rewards[-1] == -10000.0
    env.reset(options={"scenario": "train/pf1/bus3"})
    for k in range(62):
        _, _, terminated, truncated, info = env.step(np.ones(46))
    assert terminated and not truncated and info["end"] == "failed"


def test_running_out_of_time_truncates(env):
    policy = fidvr.Threshold(env)
    policy.reset("test/pf1/bus16")
    obs, steps = env.reset(options={"scenario": "test/pf1/bus16"})[0], 0
    while True:
        obs, _, terminated, truncated, info = env.step(policy.act(obs))
        steps += 1
        if terminated or truncated:
            break
    assert (steps, terminated, truncated, info["end"]) == (100, False, True, "time_up")


def test_full_length_runs_the_whole_episode():
    env = fidvr.FidvrEnv(full_length=True)
    env.reset(options={"scenario": "train/pf1/bus3"})
    rewards, ends = [], []
    while True:
        _, reward, terminated, truncated, info = env.step(np.ones(46))
        rewards.append(reward)
        ends.append(info["end"])
        if terminated or truncated:
            break
    assert len(rewards) == 100 and truncated and not terminated
    # The reference episode is its prefix.
    assert ends.index("failed") == 61
    reference = fidvr.run_episode(fidvr.FidvrEnv(), fidvr.NoControl(), "train/pf1/bus3")
    assert sum(rewards[:62]) == reference.total_reward


def test_a_raw_case_becomes_the_base_operating_point():
    """`options={"scenario": RAW}` as `fidvr evaluate --case RAW`: here the embedded case's
    own file, so the numbers are the embedded case's."""
    env = fidvr.FidvrEnv("train/pf1/bus3")
    base = fidvr.run_episode(env, fidvr.NoControl(), "train/pf1/bus3").total_reward
    obs, info = env.reset(options={"scenario": str(RAW)})
    assert info["scenario"] == "train/pf1/bus3"
    assert fidvr.run_episode(env, fidvr.NoControl()).total_reward == base
    env2 = fidvr.FidvrEnv("train/pf1/bus3", case=RAW)
    assert fidvr.run_episode(env2, fidvr.NoControl()).total_reward == base
    # And back to the config's case.
    env.reset(options={"case": None})


def test_observations_are_new_arrays(env):
    obs1, _ = env.reset(options={"scenario": "train/pf1/bus3"})
    obs2, *_ = env.step(np.ones(46))
    obs3, *_ = env.step(np.ones(46))
    assert not np.shares_memory(obs1, obs2) and not np.shares_memory(obs2, obs3)


def test_step_releases_the_gil(env):
    """While a step simulates in another thread, Python code keeps running here."""
    env.reset(options={"scenario": "train/pf1/bus3"})
    done = threading.Event()
    ones = np.ones(46)

    def run():
        for _ in range(40):
            env.step(ones)
        done.set()

    # Long switch interval: a thread that holds the GIL keeps it for 1 s at a time.
    old = sys.getswitchinterval()
    sys.setswitchinterval(1.0)
    try:
        t = threading.Thread(target=run)
        t.start()
        ticks = 0
        while not done.is_set():
            ticks += 1
            time.sleep(0)
        t.join()
    finally:
        sys.setswitchinterval(old)
    assert ticks > 40, f"only {ticks} ticks of the main thread during 40 steps"
