"""Same numbers as the CLI: episodes in Python give the total rewards of `fidvr simulate` and
`fidvr evaluate` (checked against the binary when there is one, else against its recorded
numbers)."""

from __future__ import annotations

import numpy as np
import pytest

import fidvr

TOL = 1e-9


def total_reward(env, policy, scenario, pass_time):
    obs, info = env.reset(options={"scenario": scenario})
    policy.reset(info["scenario"])
    t, total, steps = 0.0, 0.0, 0
    while True:
        obs, reward, terminated, truncated, info = env.step(
            policy.act(obs, time=t) if pass_time else policy.act(obs)
        )
        total += reward
        steps += 1
        t = info["time"]
        if terminated or truncated:
            return total, steps


def test_all_ones_actions_give_simulate_none(env, cli):
    """No shedding from plain numpy actions, no policy object at all."""
    env.reset(options={"scenario": "train/pf1/bus3"})
    total, ones = 0.0, np.ones(46)
    while True:
        _, reward, terminated, truncated, _ = env.step(ones)
        total += reward
        if terminated or truncated:
            break
    assert abs(total - cli.simulate_reward("train/pf1/bus3", "none")) <= TOL


@pytest.mark.parametrize("name", ["none", "uvls", "threshold"])
def test_baselines_give_simulate(env, cli, name):
    ep = fidvr.run_episode(env, fidvr.baseline(name, env), "train/pf1/bus3")
    assert abs(ep.total_reward - cli.simulate_reward("train/pf1/bus3", name)) <= TOL
    assert ep.steps == 62


def test_baseline_classes_are_the_named_policies(env):
    for cls, name in [(fidvr.NoControl, "none"), (fidvr.Uvls, "uvls"), (fidvr.Threshold, "threshold")]:
        a = fidvr.run_episode(env, cls(env), "train/pf2/bus5").total_reward
        b = fidvr.run_episode(env, fidvr.baseline(name), "train/pf2/bus5").total_reward
        assert a == b


@pytest.mark.parametrize(
    "scenario",
    [
        "train/pf1/bus3",  # a training scenario: its own latent
        "train/pf2/bus5",
        "test/pf1/bus87",  # unseen: the mean training latent (--adapt-budget 0)
    ],
)
def test_trained_policy_gives_evaluate(env, cli, policy_file, scenario):
    policy = fidvr.Policy.load(policy_file, env)
    total, steps = total_reward(env, policy, scenario, pass_time=True)
    reward, ref_steps = cli.evaluate(str(policy_file), scenario)
    assert abs(total - reward) <= TOL
    assert steps == ref_steps
    # run_episode does the same.
    assert fidvr.run_episode(env, policy, scenario).total_reward == total


@pytest.mark.parametrize("scenario", ["train/pf1/bus3", "test/pf1/bus87"])
def test_trained_policy_counting_steps_gives_simulate(env, cli, policy_file, scenario):
    policy = fidvr.Policy.load(policy_file)
    total, _ = total_reward(env, policy, scenario, pass_time=False)
    assert abs(total - cli.simulate_reward(scenario, str(policy_file))) <= TOL


def test_trained_policy_latents(policy_file):
    p = fidvr.Policy.load(policy_file)
    assert p.mask == "trainable"
    assert p.shape == {"observation": 154, "latent": 3, "lstm": 6, "fc": 6, "actions": 46, "criteria": 5}
    np.testing.assert_array_equal(p.mean_latent, [(0.5 - 0.75) / 2, (-0.25 + 0.5) / 2, (0.125 + 1.0) / 2])
    p.reset("train/pf2/bus5")
    np.testing.assert_array_equal(p.latent, [-0.75, 0.5, 1.0])
    p.reset("test/pf3/bus160")
    np.testing.assert_array_equal(p.latent, p.mean_latent)
    p.reset("test/pf3/bus160", latent=[0.0, 0.0, 0.0])
    np.testing.assert_array_equal(p.latent, [0.0, 0.0, 0.0])


def test_trained_policy_state_and_clone(env, policy_file):
    """The recurrent state carries over between steps (seen in the mask criteria, which the
    LSTM outputs at every step); a clone is independent; a reset forgets."""
    p = fidvr.Policy.load(policy_file, env)
    obs, _ = env.reset(options={"scenario": "train/pf1/bus3"})
    p.reset("train/pf1/bus3")
    p.act(obs, time=0.0)
    first = p.criteria
    q = p.clone()
    p.act(obs, time=0.0)
    second = p.criteria
    assert first.shape == (5,)
    assert not np.array_equal(first, second), "the LSTM state changed the criteria"
    q.act(obs, time=0.0)
    np.testing.assert_array_equal(q.criteria, second)
    p.reset("train/pf1/bus3")
    p.act(obs, time=0.0)
    np.testing.assert_array_equal(p.criteria, first)


def test_the_recorded_numbers_are_the_clis(cli, policy_file):
    """The numbers used without a binary (conftest.RECORDED) are what the binary gives now:
    a simulator change that moves them fails here, not silently in a CI without the CLI."""
    from conftest import RECORDED

    if cli.path is None:
        pytest.skip("no fidvr binary to compare with (set FIDVR_CLI)")
    for (kind, policy, scenario), recorded in RECORDED.items():
        arg = str(policy_file) if policy == "policy.json" else policy
        if kind == "simulate":
            got, want = (cli.simulate_reward(scenario, arg), None), (recorded, None)
        else:
            got, want = cli.evaluate(arg, scenario), recorded
        assert abs(got[0] - want[0]) <= TOL and got[1] == want[1], (
            f"{kind} {policy} {scenario}: the CLI gives {got[0]!r}, recorded {want[0]!r}"
        )
