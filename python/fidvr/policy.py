"""Policies that act on the environment's observations: the CLI's baselines (``none``,
``uvls``, ``threshold``) and trained policies (``policy.json`` of ``fidvr train``)."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from . import _native
from ._common import core_of


class PolicyLike(Protocol):
    def reset(self, scenario: str) -> None: ...

    def act(self, obs: np.ndarray, time: float | None = None) -> np.ndarray: ...


class BaselinePolicy:
    """A built-in policy of the CLI, for the environment ``env`` (default: ``rlgc``).

    Call ``reset(scenario_id)`` at the start of every episode (the relays learn the fault
    times), then ``act(obs)`` once per control step from t = 0. ``time`` is accepted for a
    common interface with :class:`Policy` and ignored: the baselines count their control
    steps, as in the CLI."""

    def __init__(self, name: str, env: Any = None) -> None:
        self._core = _native.BaselineCore(name, core_of(env))

    @property
    def name(self) -> str:
        return self._core.name

    def reset(self, scenario: str) -> None:
        self._core.reset(scenario)

    def act(self, obs: Any, time: float | None = None) -> np.ndarray:
        return self._core.act(obs)

    __call__ = act

    def __repr__(self) -> str:
        return f"fidvr.BaselinePolicy({self.name!r})"


class NoControl(BaselinePolicy):
    """Never sheds (``--policy none``)."""

    def __init__(self, env: Any = None) -> None:
        super().__init__("none", env)


class Uvls(BaselinePolicy):
    """Under-voltage load-shedding relays at every action bus, the default stages
    (``--policy uvls``)."""

    def __init__(self, env: Any = None) -> None:
        super().__init__("uvls", env)


class Threshold(BaselinePolicy):
    """The voltage threshold rule of the config's ``[threshold]`` (``--policy threshold``)."""

    def __init__(self, env: Any = None) -> None:
        super().__init__("threshold", env)


def baseline(name: str, env: Any = None) -> BaselinePolicy:
    """``"none"``, ``"uvls"`` or ``"threshold"`` as a policy."""
    return BaselinePolicy(name, env)


class Policy:
    """A trained policy (``policy.json`` of ``fidvr train``): its LSTM with the recurrent
    state, the observation normalization, the mask and the latent.

    ``reset(scenario)`` zeroes the state and takes the scenario's training latent, or the
    mean training latent on a scenario it was not trained on (``fidvr evaluate
    --adapt-budget 0``); ``act(obs, time)`` gives the action. Pass ``time`` = the simulated
    time at the start of the step (``info["time"]`` of the previous step, 0 after a reset)
    to match ``fidvr evaluate`` and ``fidvr simulate --policy FILE`` bit for bit; without it
    the policy counts control steps (which can differ from the simulated time in the last
    bits, and that only matters for a mask boundary hit exactly)."""

    def __init__(self, core: Any) -> None:
        self._core = core

    @classmethod
    def load(cls, path: str | os.PathLike, env: Any = None) -> "Policy":
        """Reads a policy file and checks it against ``env`` (default: the ``rlgc``
        environment). A missing file raises FileNotFoundError, one that is not a policy or
        does not fit the environment ValueError."""
        return cls(_native.LearnedCore.load(os.fspath(path), core_of(env)))

    def reset(self, scenario: str, latent: Any = None) -> None:
        self._core.reset(scenario, None if latent is None else [float(v) for v in np.ravel(latent)])

    def act(self, obs: Any, time: float | None = None) -> np.ndarray:
        return self._core.act(obs, None if time is None else float(time))

    __call__ = act

    def clone(self) -> "Policy":
        """An independent copy (its own recurrent state): one per sub-environment."""
        return Policy(self._core.clone())

    @property
    def latent(self) -> np.ndarray:
        """The latent read in this episode (settable, e.g. for a latent search)."""
        return self._core.latent

    @latent.setter
    def latent(self, value: Any) -> None:
        self._core.latent = [float(v) for v in np.ravel(value)]

    @property
    def mean_latent(self) -> np.ndarray:
        return self._core.mean_latent

    @property
    def training_latents(self) -> dict[str, np.ndarray]:
        return self._core.training_latents

    @property
    def mask(self) -> str:
        """``none``, ``fixed`` or ``trainable``."""
        return self._core.mask

    @property
    def criteria(self) -> np.ndarray:
        """The last step's mask criteria ``[Vth1, Vth2, Vth3, t1, t2]`` (trainable mask)."""
        return self._core.criteria

    @property
    def shape(self) -> dict[str, int]:
        return self._core.shape

    @property
    def n_params(self) -> int:
        return self._core.n_params

    def __repr__(self) -> str:
        return f"fidvr.Policy({self._core.path!r}, mask={self.mask!r}, shape={self.shape})"


@dataclass
class Episode:
    """One episode's result (what ``fidvr simulate`` prints and writes to summary.json)."""

    scenario: str
    total_reward: float
    steps: int
    end: str | None
    failed: bool
    shed_mw: float
    rewards: list[float] = field(repr=False, default_factory=list)


def run_episode(
    env: Any,
    policy: PolicyLike,
    scenario: str | None = None,
    seed: int | None = None,
) -> Episode:
    """Runs one episode of ``policy`` on ``env`` (a :class:`fidvr.FidvrEnv`, possibly
    wrapped) and returns its totals. The time passed to the policy is the environment's
    (as ``fidvr evaluate`` does)."""
    options = None if scenario is None else {"scenario": scenario}
    obs, info = env.reset(seed=seed, options=options)
    policy.reset(info["scenario"])
    t, total, shed, rewards = 0.0, 0.0, 0.0, []
    while True:
        obs, reward, terminated, truncated, info = env.step(policy.act(obs, time=t))
        rewards.append(reward)
        total += reward
        for mw in info["shed_mw"].tolist():  # in order, as the CLI sums
            shed += mw
        t = info["time"]
        if terminated or truncated:
            return Episode(
                scenario=env.unwrapped.scenario_id,
                total_reward=total,
                steps=len(rewards),
                end=info["end"],
                failed=bool(info["failed"]),
                shed_mw=shed,
                rewards=rewards,
            )
