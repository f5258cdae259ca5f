"""fidvr: the FIDVR load-shedding environment and fidvr's trained policies, from Python.

The simulator, the environment and the policies are fidvr's Rust code (the same as the
``fidvr`` command line's, so the same numbers), bound with pyo3::

    import gymnasium, fidvr
    env = gymnasium.make("fidvr/FIDVR-v0", scenario="train/pf1/bus3", env_config="rlgc")
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

Importing the package registers ``fidvr/FIDVR-v0`` (with a vector entry point:
``gymnasium.make_vec("fidvr/FIDVR-v0", num_envs=2, vectorization_mode="vector_entry_point")``).
"""

from __future__ import annotations

import gymnasium

from . import _native
from .env import FidvrEnv
from .policy import (
    BaselinePolicy,
    Episode,
    NoControl,
    Policy,
    Threshold,
    Uvls,
    baseline,
    run_episode,
)
from .vector import FidvrVectorEnv

__all__ = [
    "FidvrEnv",
    "FidvrVectorEnv",
    "Policy",
    "BaselinePolicy",
    "NoControl",
    "Uvls",
    "Threshold",
    "baseline",
    "run_episode",
    "Episode",
    "scenario_ids",
    "ENV_ID",
]

#: The gymnasium id.
ENV_ID = "fidvr/FIDVR-v0"


def scenario_ids(set_name: str = "train") -> list[str]:
    """The paper's scenario ids: ``train`` (36) or ``test`` (136), as ``fidvr scenarios``."""
    return _native.scenario_ids(set_name)


if ENV_ID not in gymnasium.registry:
    # The environment ends its own episodes (100 control steps at most): no TimeLimit.
    gymnasium.register(
        id=ENV_ID,
        entry_point="fidvr.env:FidvrEnv",
        vector_entry_point="fidvr.vector:FidvrVectorEnv",
        max_episode_steps=None,
        nondeterministic=False,
    )
