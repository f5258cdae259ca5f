"""``fidvr.FidvrVectorEnv``: N FIDVR environments stepped on Rust threads in one call."""

from __future__ import annotations

import os
from typing import Any, Sequence

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _native
from ._common import check_spec, is_case_path, load_info, pick, spaces_for


class FidvrVectorEnv(VectorEnv):
    """``num_envs`` independent FIDVR environments. ``step`` takes actions of shape
    ``(num_envs, 46)`` and steps every sub-environment in parallel on ``num_threads`` Rust
    threads (default: one per core, at most one per environment) with the GIL released.

    Autoreset is gymnasium's default next-step mode (``metadata["autoreset_mode"]``): a
    sub-environment whose episode ended is reset by the following ``step``, which ignores its
    action and returns its first observation with reward 0 (``info["reset"]`` marks it).

    Args:
        num_envs: sub-environments.
        scenario: per reset, as for :class:`fidvr.FidvrEnv` (an id, ``"train"``, ``"test"``),
            or a list with one specification per sub-environment. Sets are drawn with each
            sub-environment's own generator, seeded by ``reset(seed=...)`` (``seed + i``).
        env_config, case, dyr, full_length: as for :class:`fidvr.FidvrEnv`.
        num_threads: Rust threads stepping the sub-environments.

    ``info`` holds arrays over the sub-environments (each key with its ``_key`` mask, as
    gymnasium's vector environments do): ``time``, ``shed_mw`` ``(num_envs, 46)``,
    ``remaining_load_mw``, ``failed``, ``invalid_actions``, ``unconverged_network_solutions``,
    ``diverged``, ``end``, ``scenario`` and ``reset``.
    """

    metadata: dict[str, Any] = {
        "render_modes": [],
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 2,
        scenario: str | Sequence[str] = "train",
        env_config: str | os.PathLike = "rlgc",
        case: str | os.PathLike | None = None,
        dyr: str | os.PathLike | None = None,
        num_threads: int | None = None,
        full_length: bool = False,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None:
            raise ValueError(f"fidvr.FidvrVectorEnv has no render modes, got {render_mode!r}")
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.render_mode = None
        self.num_envs = int(num_envs)
        self._specs = self._per_env(scenario)
        self._core = _native.VecEnvCore(
            self.num_envs,
            os.fspath(env_config),
            None if case is None else os.fspath(case),
            None if dyr is None else os.fspath(dyr),
            num_threads,
            bool(full_length),
        )
        self._info = load_info(self._core)
        self.single_observation_space, self.single_action_space = spaces_for(self._info)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._rngs = [np.random.default_rng() for _ in range(self.num_envs)]
        # Sub-environments whose episode ended in the last step: the next step resets them.
        self._ended: list[int] = []
        self._no_resets: list[str | None] = [None] * self.num_envs
        self.closed = False

    def _per_env(self, scenario: Any) -> list[str]:
        specs = [scenario] * self.num_envs if isinstance(scenario, (str, os.PathLike)) else list(scenario)
        if len(specs) != self.num_envs:
            raise ValueError(
                f"{len(specs)} scenario specifications for {self.num_envs} sub-environments"
            )
        for s in specs:
            check_spec(s)
            if is_case_path(s):
                raise ValueError(
                    "a vector environment takes its case at construction (case=...), not per reset"
                )
        return [os.fspath(s) for s in specs]

    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Resets every sub-environment (or those of ``options["reset_mask"]``).
        ``options["scenario"]``: one specification for all, or one per sub-environment, for
        this reset only."""
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        specs = self._per_env(options.pop("scenario")) if "scenario" in options else self._specs
        if options:
            raise ValueError(
                f"unknown reset option(s) {sorted(options)}; expected 'scenario' and 'reset_mask'"
            )
        if mask is None:
            mask = np.ones(self.num_envs, dtype=np.bool_)
        else:
            mask = np.asarray(mask)
            if mask.shape != (self.num_envs,) or mask.dtype != np.bool_:
                raise ValueError(
                    f"options['reset_mask'] must be a bool array of shape ({self.num_envs},)"
                )
        if seed is None:
            seeds: list[int | None] = [None] * self.num_envs
        elif isinstance(seed, (int, np.integer)):
            self._np_random, self._np_random_seed = seeding.np_random(int(seed))
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(
                    f"{len(seeds)} seeds for {self.num_envs} sub-environments"
                )
        for i, s in enumerate(seeds):
            if mask[i] and s is not None:
                self._rngs[i] = np.random.default_rng(s)
        ids = [pick(specs[i], self._rngs[i]) if mask[i] else None for i in range(self.num_envs)]
        obs = self._core.reset(ids)
        self._ended = [i for i in self._ended if not mask[i]]
        scen = np.array(self._core.scenario_ids, dtype=object)
        return obs, {"scenario": scen, "_scenario": mask.copy()}

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if self._ended:
            resets: list[str | None] = [None] * self.num_envs
            for i in self._ended:
                resets[i] = pick(self._specs[i], self._rngs[i])
        else:
            resets = self._no_resets
        obs, rewards, terminated, truncated, info, self._ended = self._core.step(actions, resets)
        return obs, rewards, terminated, truncated, info

    def close_extras(self, **kwargs: Any) -> None:
        """The threads end with the environment."""

    # -- names and details -----------------------------------------------------------------

    @property
    def num_threads(self) -> int:
        return self._core.num_threads

    @property
    def scenario_ids(self) -> list[str | None]:
        return self._core.scenario_ids

    @property
    def observation_names(self) -> list[str]:
        return list(self._info["observation_names"])

    @property
    def observed_buses(self) -> list[int]:
        return list(self._info["observed_buses"])

    @property
    def action_buses(self) -> list[int]:
        return list(self._info["action_buses"])

    @property
    def action_names(self) -> list[str]:
        return list(self._info["action_load_buses"])

    @property
    def env_info(self) -> dict[str, Any]:
        return load_info(self._core)

    @property
    def rust_step_seconds(self) -> float:
        """Seconds spent in the Rust steps, summed over the sub-environments."""
        return self._core.rust_step_seconds

    @property
    def step_count(self) -> int:
        return self._core.step_count

    def reset_counters(self) -> None:
        self._core.reset_counters()
