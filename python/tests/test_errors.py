"""Bad input raises Python exceptions with clear messages (the CLI's where it has one), and
never panics across the boundary."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

import fidvr

from conftest import REPO, make_policy


@pytest.fixture()
def running(env):
    env.reset(options={"scenario": "train/pf1/bus3"})
    return env


@pytest.mark.parametrize(
    "action, shape",
    [(np.ones(45), "(45,)"), (np.ones((1, 46)), "(1, 46)"), (np.float64(1.0), "()"), ([1.0] * 47, "(47,)")],
)
def test_wrong_action_shapes(running, action, shape):
    with pytest.raises(ValueError, match=re.escape(f"action has shape {shape}; this environment takes (46,): one value in [-1, 1] per action bus")):
        running.step(action)


@pytest.mark.parametrize("value, name", [(np.nan, "NaN"), (np.inf, "inf"), (-np.inf, "-inf")])
def test_non_finite_actions(running, value, name):
    a = np.ones(46)
    a[3] = value
    bus = running.action_buses[3]
    with pytest.raises(ValueError, match=re.escape(f"action[3] (action bus {bus}) is {name}: every action must be a finite number in [-1, 1]")):
        running.step(a)
    # The episode is untouched: the next valid step is its first.
    _, _, _, _, info = running.step(np.ones(46))
    assert info["time"] == pytest.approx(0.1)


def test_other_action_types_are_converted(running):
    running.step([1.0] * 46)
    running.step(np.ones(46, dtype=np.float32))
    running.step(np.ones(92)[::2])  # not contiguous
    with pytest.raises(ValueError):
        running.step(["x"] * 46)


def test_out_of_range_actions_are_clipped(running):
    for _ in range(11):
        running.step(np.ones(46))
    _, _, _, _, a = running.step(np.full(46, -5.0))
    running.reset(options={"scenario": "train/pf1/bus3"})
    for _ in range(11):
        running.step(np.ones(46))
    _, _, _, _, b = running.step(-np.ones(46))
    np.testing.assert_array_equal(a["shed_mw"], b["shed_mw"])


def test_unknown_scenarios(env):
    with pytest.raises(ValueError, match=re.escape('unknown scenario set or id "train/pf9/bus3"; expected train, test or an id')):
        env.reset(options={"scenario": "train/pf9/bus3"})
    with pytest.raises(ValueError, match="pf3 is an operating point: give a fault scenario"):
        env.reset(options={"scenario": "pf3"})
    with pytest.raises(ValueError, match="unknown scenario set or id"):
        fidvr.FidvrEnv("nonsense")
    with pytest.raises(ValueError, match="unknown scenario set"):
        fidvr.scenario_ids("validation")
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"scenaro": "train/pf1/bus3"})
    with pytest.raises(ValueError, match="unknown scenario set or id"):
        fidvr.NoControl().reset("train/pf1/bus99")


def test_missing_files(env, tmp_path):
    missing = tmp_path / "nothing.raw"
    with pytest.raises(FileNotFoundError, match=re.escape(f"no such file: {missing}")):
        env.reset(options={"scenario": str(missing)})
    with pytest.raises(FileNotFoundError, match=re.escape(f"no such file: {missing}")):
        fidvr.FidvrEnv(case=missing)
    with pytest.raises(FileNotFoundError, match="no such file"):
        fidvr.FidvrEnv(dyr=tmp_path / "nothing.dyr")
    with pytest.raises(FileNotFoundError, match=re.escape(f"cannot read {tmp_path / 'policy.json'}: No such file")):
        fidvr.Policy.load(tmp_path / "policy.json")
    # The environment still works after the refused case.
    obs, info = env.reset(options={"scenario": "train/pf1/bus3"})
    assert info["scenario"] == "train/pf1/bus3"


def test_bad_case_and_config(tmp_path):
    bad = tmp_path / "bad.raw"
    bad.write_text("0, 100.0, 33\nnot a case\n")
    # A header and no bus records is no case: the reader says so, with file and line.
    with pytest.raises(ValueError, match=r"bad\.raw:2: bus record: no bus records"):
        fidvr.FidvrEnv(case=bad)
    with pytest.raises(ValueError, match=re.escape('no environment config "nope": built in are rlgc and paper, or give a .toml file')):
        fidvr.FidvrEnv(env_config="nope")
    cfg = tmp_path / "x.toml"
    cfg.write_text((REPO / "configs/env/rlgc.toml").read_text().replace("max_shed_fraction = 0.2", "max_shed_fraction = 7"))
    with pytest.raises(ValueError, match=r"field .action.max_shed_fraction.: in \(0, 1\], got 7"):
        fidvr.FidvrEnv(env_config=str(cfg))


def test_bad_policy_files(tmp_path):
    junk = tmp_path / "junk.json"
    junk.write_text("{}")
    with pytest.raises(ValueError, match=re.escape(f"{junk} is not a trained policy")):
        fidvr.Policy.load(junk)
    good = json.loads(make_policy(tmp_path / "p.json").read_text())

    def variant(name, change):
        p = json.loads(json.dumps(good))
        change(p)
        f = tmp_path / name
        f.write_text(json.dumps(p))
        return f

    with pytest.raises(ValueError, match="was trained for 150 observations and 46 actions; this environment has 154 and 46"):
        fidvr.Policy.load(variant("obs.json", lambda p: p["shape"].update(observation=150)))
    with pytest.raises(ValueError, match="parameters where its shape needs"):
        fidvr.Policy.load(variant("params.json", lambda p: p["params"].pop()))
    with pytest.raises(ValueError, match="parameters where its shape needs more than fit in memory"):
        fidvr.Policy.load(variant("huge.json", lambda p: p["shape"].update(lstm=2**62)))
    with pytest.raises(ValueError, match="normalization of"):
        fidvr.Policy.load(variant("norm.json", lambda p: p["normalizer"]["mean"].pop()))
    with pytest.raises(ValueError, match="the latent of train/pf1/bus3 has 2 values, not 3"):
        fidvr.Policy.load(variant("latent.json", lambda p: p["latents"]["latents"]["train/pf1/bus3"].pop()))
    with pytest.raises(ValueError, match="a trainable mask needs 5 criterion outputs"):
        def no_criteria(p):
            p["shape"]["criteria"] = 0
            p["params"] = p["params"][: len(p["params"]) - 5 - 5 * 6]
        fidvr.Policy.load(variant("criteria.json", no_criteria))


def test_calls_out_of_order(policy_file):
    env = fidvr.FidvrEnv()
    with pytest.raises(RuntimeError, match=re.escape("call reset() before step()")):
        env.step(np.ones(46))
    env.reset(options={"scenario": "train/pf1/bus3"})
    for _ in range(62):
        env.step(np.ones(46))
    with pytest.raises(RuntimeError, match="the episode has ended"):
        env.step(np.ones(46))
    with pytest.raises(RuntimeError, match=re.escape("call reset(scenario) before act()")):
        fidvr.Uvls().act(np.ones(154))
    with pytest.raises(RuntimeError, match=re.escape("call reset(scenario) before act()")):
        fidvr.Policy.load(policy_file).act(np.ones(154))


def test_policy_inputs(policy_file):
    p = fidvr.Policy.load(policy_file)
    p.reset("train/pf1/bus3")
    with pytest.raises(ValueError, match=re.escape("observation has shape (153,); this environment takes (154,)")):
        p.act(np.ones(153))
    with pytest.raises(ValueError, match="latent of 2 values; this policy reads 3"):
        p.reset("train/pf1/bus3", latent=[0.0, 0.0])
    with pytest.raises(ValueError, match="latent of 4 values"):
        p.latent = np.zeros(4)
    b = fidvr.Threshold()
    b.reset("train/pf1/bus3")
    with pytest.raises(ValueError, match=re.escape("observation has shape (2, 154)")):
        b.act(np.ones((2, 154)))
    with pytest.raises(ValueError, match=re.escape('unknown policy "mpc"; expected none, uvls or threshold')):
        fidvr.baseline("mpc")
    with pytest.raises(TypeError, match="expected a fidvr environment"):
        fidvr.Uvls(env=object())
    # NaN observations are not an error for a policy (it is the environment that refuses
    # non-finite actions), and never a panic.
    p.act(np.full(154, np.nan))
    b.act(np.full(154, np.nan))


def test_vector_env_inputs():
    venv = fidvr.FidvrVectorEnv(2, scenario="train/pf1/bus3", num_threads=2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=re.escape("actions have shape (46,); this vector environment takes (2, 46)")):
        venv.step(np.ones(46))
    a = np.ones((2, 46))
    a[1, 0] = np.nan
    with pytest.raises(ValueError, match=re.escape("sub-environment 1: action[0]")):
        venv.step(a)
    with pytest.raises(ValueError, match="2 scenario specifications for 3 sub-environments"):
        fidvr.FidvrVectorEnv(3, scenario=["train", "test"])
    with pytest.raises(ValueError, match="num_envs must be a positive integer"):
        fidvr.FidvrVectorEnv(0)
    with pytest.raises(ValueError, match="unknown scenario set or id"):
        venv.reset(options={"scenario": "train/pf0/bus1"})


def test_a_policy_trained_for_another_environment_is_refused(tmp_path, env):
    # The provenance `fidvr train` writes: the environment's name, case digest and settings.
    info = env.env_info
    p = json.loads(make_policy(tmp_path / "p.json").read_text())
    p["provenance"] = {
        "method": "ars",
        "seed": 1,
        "iteration": 1,
        "environment": info["config"],
        "case_digest": info["case_digest"],
        "fidvr_version": "0.1.0",
        "training": {"method": "ars", "iterations": 1, "scenarios_per_direction": 1},
    }
    ours = tmp_path / "ours.json"
    ours.write_text(json.dumps(p))
    fidvr.Policy.load(ours, env)
    # Recorded settings as TOML text; a key the record lacks is not compared.
    p["provenance"]["environment_settings"] = "steps_per_second = 120\n"
    coarse = tmp_path / "coarse.json"
    coarse.write_text(json.dumps(p))
    with pytest.raises(ValueError, match=re.escape("steps_per_second: 120 and 240")):
        fidvr.Policy.load(coarse, env)
    p["provenance"]["environment"] = "paper"
    renamed = tmp_path / "renamed.json"
    renamed.write_text(json.dumps(p))
    with pytest.raises(ValueError, match="trained for the environment config 'paper'"):
        fidvr.Policy.load(renamed, env)
