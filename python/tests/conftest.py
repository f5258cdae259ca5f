"""Shared fixtures: the CLI binary to cross-check against, a small policy file, an
environment."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

import fidvr

REPO = Path(__file__).resolve().parents[2]

# The CLI's numbers for the checks below, from `fidvr simulate --scenario train/pf1/bus3
# --policy none|uvls|threshold` (summary.json's total_reward) and `fidvr evaluate --policy
# <make_policy()> --set ID --adapt-budget 0 --json` (outcomes[0].reward), used when no CLI
# binary is found (FIDVR_CLI, or target/release/fidvr of the repository).
RECORDED = {
    ("simulate", "none", "train/pf1/bus3"): -13434.722124511038,
    ("simulate", "uvls", "train/pf1/bus3"): -14078.193564925139,
    ("simulate", "threshold", "train/pf1/bus3"): -4168.499608858876,
    ("simulate", "policy.json", "train/pf1/bus3"): -3353.749423023106,
    ("simulate", "policy.json", "test/pf1/bus87"): -100.0018553741479,
    ("evaluate", "policy.json", "train/pf1/bus3"): (-3353.749423023106, 62),
    ("evaluate", "policy.json", "train/pf2/bus5"): (-2894.8762147121884, 62),
    ("evaluate", "policy.json", "test/pf1/bus87"): (-100.0018553741479, 56),
}


def find_cli() -> Path | None:
    """The fidvr binary: $FIDVR_CLI (`none`: use the recorded numbers), else
    target/release/fidvr of this repository."""
    env = os.environ.get("FIDVR_CLI")
    if env == "none":
        return None
    if env:
        p = Path(env)
        if not p.is_file():
            raise FileNotFoundError(f"FIDVR_CLI={env}: no such file")
        return p
    p = REPO / "target" / "release" / "fidvr"
    return p if p.is_file() else None


class Cli:
    """Runs the fidvr binary, or answers from RECORDED when there is none."""

    def __init__(self, path: Path | None, tmp: Path) -> None:
        self.path = path
        self.tmp = tmp

    def simulate_reward(self, scenario: str, policy: str) -> float:
        if self.path is None:
            key = ("simulate", Path(policy).name, scenario)
            if key not in RECORDED:
                pytest.skip("no fidvr binary to compare with (set FIDVR_CLI)")
            return RECORDED[key]
        out = self.tmp / f"sim-{len(list(self.tmp.iterdir()))}"
        subprocess.run(
            [str(self.path), "simulate", "--scenario", scenario, "--policy", policy, "--out", str(out)],
            check=True,
            capture_output=True,
        )
        return json.loads((out / "summary.json").read_text())["total_reward"]

    def evaluate(self, policy: str, scenario: str) -> tuple[float, int]:
        """`fidvr evaluate --policy P --set ID --adapt-budget 0`: (reward, steps)."""
        if self.path is None:
            key = ("evaluate", Path(policy).name, scenario)
            if key not in RECORDED:
                pytest.skip("no fidvr binary to compare with (set FIDVR_CLI)")
            return RECORDED[key]
        r = subprocess.run(
            [str(self.path), "evaluate", "--policy", policy, "--set", scenario, "--adapt-budget", "0", "--json"],
            check=True,
            capture_output=True,
        )
        o = json.loads(r.stdout)["outcomes"][0]
        return o["reward"], o["steps"]


@pytest.fixture(scope="session")
def cli(tmp_path_factory) -> Cli:
    return Cli(find_cli(), tmp_path_factory.mktemp("cli"))


def _lcg(seed: int):
    """Deterministic uniform numbers in [-1, 1) from integer arithmetic only (no platform
    libm, no numpy stream), so the policy file is the same bytes everywhere."""
    x = seed
    while True:
        x = (6364136223846793005 * x + 1442695040888963407) % (1 << 64)
        yield ((x >> 11) / float(1 << 53)) * 2.0 - 1.0


def make_policy(path: Path, latent: int = 3, lstm: int = 6, fc: int = 6) -> Path:
    """A small untrained policy with a trainable mask and training latents for two scenarios,
    in the format of `fidvr train`'s policy.json."""
    obs, actions, criteria = 154, 46, 5
    x, o = obs + latent, actions + criteria
    n = 4 * lstm * (x + lstm) + 4 * lstm + fc * lstm + fc + o * fc + o
    u = _lcg(7)
    params = [0.4 * next(u) for _ in range(n)]
    # Start the action outputs near "shed a little" so that the mask decides.
    for k in range(n - o, n - o + actions):
        params[k] = 0.6
    policy = {
        "shape": {"observation": obs, "latent": latent, "lstm": lstm, "fc": fc, "actions": actions, "criteria": criteria},
        "params": params,
        "normalizer": {"mean": [0.95] * 108 + [1.0] * 46, "inv_std": [10.0] * 108 + [1.0] * 46},
        "mask": "trainable",
        "latents": {
            "dim": latent,
            "latents": {
                "train/pf1/bus3": [0.5, -0.25, 0.125][:latent],
                "train/pf2/bus5": [-0.75, 0.5, 1.0][:latent],
            },
        },
    }
    path.write_text(json.dumps(policy))
    return path


@pytest.fixture(scope="session")
def policy_file(tmp_path_factory) -> Path:
    return make_policy(tmp_path_factory.mktemp("policy") / "policy.json")


@pytest.fixture(scope="session")
def env() -> fidvr.FidvrEnv:
    return fidvr.FidvrEnv()
