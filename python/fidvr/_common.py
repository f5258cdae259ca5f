"""What the environment classes share: spaces from the Rust environment's description, and
how a scenario specification turns into one scenario id."""

from __future__ import annotations

import json
import os
from typing import Any

import numpy as np
from gymnasium import spaces

from . import _native

#: The scenario sets: a reset with one of these names draws one of its scenarios.
SCENARIO_SETS = ("train", "test")

_SET_IDS: dict[str, list[str]] = {}


def set_ids(name: str) -> list[str]:
    """The ids of a scenario set (cached)."""
    if name not in _SET_IDS:
        _SET_IDS[name] = _native.scenario_ids(name)
    return _SET_IDS[name]


def is_case_path(spec: Any) -> bool:
    """Whether a scenario specification is a RAW file (a case to use as the base operating
    point, as ``fidvr evaluate --case`` does) rather than a scenario id or set name: a path
    object, a name ending in ``.raw``, or an existing file that is not a scenario id."""
    if isinstance(spec, os.PathLike):
        return True
    if not isinstance(spec, str) or spec in SCENARIO_SETS:
        return False
    if spec.lower().endswith(".raw"):
        return True
    if not os.path.isfile(spec):
        return False
    try:
        _native.scenario_info(spec)
    except ValueError:
        return True
    return False


def check_spec(spec: Any) -> None:
    """Raises ValueError (or TypeError) for a scenario specification that names nothing."""
    if is_case_path(spec):
        return
    if not isinstance(spec, str):
        raise TypeError(
            f"a scenario is a scenario id, 'train', 'test' or a RAW path, got {type(spec).__name__}"
        )
    if spec not in SCENARIO_SETS:
        _native.scenario_info(spec)


def pick(spec: str, rng: np.random.Generator) -> str:
    """One scenario id for a specification: the id itself, or a scenario of the named set
    drawn with ``rng``."""
    if spec in SCENARIO_SETS:
        ids = set_ids(spec)
        return ids[int(rng.integers(len(ids)))]
    return spec


def spaces_for(info: dict) -> tuple[spaces.Box, spaces.Box]:
    """``(observation_space, action_space)``, both float64: the observed voltages in
    ``[0, float max]`` pu then the remaining load fractions in ``[0, 1]``; one action per
    action bus in ``[-1, 1]``."""
    n_v = len(info["observed_buses"])
    n_a = info["action_size"]
    low = np.zeros(n_v + n_a, dtype=np.float64)
    high = np.concatenate(
        [np.full(n_v, np.finfo(np.float64).max), np.ones(n_a)]
    ).astype(np.float64)
    obs = spaces.Box(low=low, high=high, dtype=np.float64)
    act = spaces.Box(low=-1.0, high=1.0, shape=(n_a,), dtype=np.float64)
    return obs, act


def load_info(core: Any) -> dict:
    """The environment description (what ``fidvr env-info --json`` prints)."""
    return json.loads(core.info_json)


def core_of(env: Any) -> Any:
    """The Rust environment behind a fidvr environment (wrappers removed), or None."""
    if env is None:
        return None
    inner = getattr(env, "unwrapped", env)
    core = getattr(inner, "_core", None)
    if core is None:
        raise TypeError(
            f"expected a fidvr environment (fidvr.FidvrEnv or fidvr.FidvrVectorEnv), got {type(env).__name__}"
        )
    return core
