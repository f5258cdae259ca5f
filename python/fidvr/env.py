"""``fidvr.FidvrEnv``: the FIDVR load-shedding environment as a gymnasium environment."""

from __future__ import annotations

import os
from typing import Any

import gymnasium as gym
import numpy as np

from . import _native
from ._common import check_spec, is_case_path, load_info, pick, spaces_for

_UNSET = object()


class FidvrEnv(gym.Env):
    """One FIDVR episode per reset: a fault scenario on the IEEE 300-bus grid with its 47
    composite loads, one action per action bus every 0.1 s, the reference environment's
    reward (the same simulator and numbers as the ``fidvr`` command line, no JVM).

    Args:
        scenario: what a reset runs unless its ``options`` say otherwise: a scenario id
            (``"train/pf1/bus3"``, ``"pf3/no-fault"``), a set name (``"train"``, ``"test"``:
            one of its scenarios drawn with the environment's seeded ``np_random`` at every
            reset), or a RAW file (it becomes the base operating point, as ``--case``; the
            scenarios are then drawn from the training set).
        env_config: ``"rlgc"`` (default), ``"paper"``, or an environment config TOML file.
        case: a RAW file as the base operating point (pf1; pf2 to pf4 scaled from it), as
            ``fidvr evaluate --case``.
        dyr: a DYR file with the composite loads, as ``--dyr``.
        full_length: run every episode its 10 s (what ``fidvr evaluate`` runs); the failure
            and stop rules are then reported in ``info["end"]`` but do not end it.

    Spaces (float64, so that the numbers are the simulator's own bits):
    ``observation_space`` is ``Box(154,)``: the 108 observed bus voltages (pu, in
    ``observed_buses`` order), then the remaining load fraction of each of the 46 action
    buses; ``action_space`` is ``Box(-1, 1, (46,))``: -1 sheds 20 % of the bus's initial load
    this step, +1 nothing (values outside are clipped; NaN or inf raise ValueError).

    ``step`` returns ``(obs, reward, terminated, truncated, info)``: ``terminated`` when the
    failure rule, the stop rule or a divergence ended the episode, ``truncated`` when it ran
    out of time (``info["end"] == "time_up"``); in full-length mode only a divergence
    terminates. ``info`` has ``time`` (s, at the end of the step), ``shed_mw`` (per action
    bus, this step), ``remaining_load_mw``, ``failed``, ``diverged`` (None or the message),
    ``invalid_actions``, ``unconverged_network_solutions`` (network solutions in the step whose
    iteration stopped short of the tolerance: near collapse a stalling motor can leave no
    fixed point, and the last iterate is used) and ``end`` (None, ``"failed"``, ``"stopped"``,
    ``"time_up"`` or ``"diverged"``).
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        scenario: str | os.PathLike = "train/pf1/bus3",
        env_config: str | os.PathLike = "rlgc",
        case: str | os.PathLike | None = None,
        dyr: str | os.PathLike | None = None,
        full_length: bool = False,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"fidvr.FidvrEnv has no render modes, got {render_mode!r}")
        self.render_mode = None
        check_spec(scenario)
        if is_case_path(scenario):
            case, scenario = scenario, "train"
        self._scenario_spec = scenario
        self._env_config = os.fspath(env_config)
        self._dyr = None if dyr is None else os.fspath(dyr)
        self._case = None if case is None else os.fspath(case)
        self._full_length = bool(full_length)
        self._build()

    def _build(self) -> None:
        self._core = _native.EnvCore(
            self._env_config, self._case, self._dyr, self._full_length
        )
        self._info = load_info(self._core)
        self.observation_space, self.action_space = spaces_for(self._info)

    # -- gymnasium API ---------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Starts an episode. ``options`` may hold ``"scenario"`` (an id, ``"train"`` /
        ``"test"`` to draw one with the seeded generator, or a RAW path as in the
        constructor) and ``"case"`` (a RAW path, or None for the config's own case; the
        environment is rebuilt when the case changes, about 30 ms). Returns the first
        observation and ``{"scenario": id, "time": 0.0}``."""
        super().reset(seed=seed)
        options = dict(options or {})
        spec = options.pop("scenario", self._scenario_spec)
        case = options.pop("case", _UNSET)
        if options:
            raise ValueError(
                f"unknown reset option(s) {sorted(options)}; expected 'scenario' and 'case'"
            )
        check_spec(spec)
        if is_case_path(spec):
            case, spec = spec, self._scenario_spec
        if case is not _UNSET:
            case = None if case is None else os.fspath(case)
            if case != self._case:
                previous = self._case
                self._case = case
                try:
                    self._build()
                except BaseException:
                    self._case = previous
                    raise
        scenario = pick(spec, self.np_random)
        obs = self._core.reset(scenario)
        return obs, {"scenario": scenario, "time": 0.0}

    def step(
        self, action: Any
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        return self._core.step(action)

    def close(self) -> None:
        """Nothing to release early; safe to call more than once."""

    # -- names and details -----------------------------------------------------------------

    @property
    def scenario_id(self) -> str | None:
        """The scenario of the running (or last) episode."""
        return self._core.scenario_id

    @property
    def observation_names(self) -> list[str]:
        """``v_<bus>`` for the voltages, then ``remaining_<bus>_loadBus``."""
        return list(self._info["observation_names"])

    @property
    def observed_buses(self) -> list[int]:
        """Bus numbers of the observed voltages, in observation order."""
        return list(self._info["observed_buses"])

    @property
    def action_buses(self) -> list[int]:
        """Bus numbers of the action buses (the composite loads' high-voltage buses), in
        action order."""
        return list(self._info["action_buses"])

    @property
    def action_names(self) -> list[str]:
        """The shedding targets, ``<bus>_loadBus``, in action order."""
        return list(self._info["action_load_buses"])

    @property
    def env_info(self) -> dict[str, Any]:
        """Everything ``fidvr env-info --json`` prints: names, sizes, reward parameters,
        composite loads, the initial-limit violations."""
        return load_info(self._core)

    @property
    def config_name(self) -> str:
        return self._info["config"]

    @property
    def control_step_s(self) -> float:
        return float(self._info["control_step_s"])

    @property
    def full_length(self) -> bool:
        return self._core.full_length

    @property
    def rust_step_seconds(self) -> float:
        """Seconds spent in the Rust step since the last ``reset_counters()`` (benchmarks)."""
        return self._core.rust_step_seconds

    @property
    def step_count(self) -> int:
        return self._core.step_count

    def reset_counters(self) -> None:
        self._core.reset_counters()
