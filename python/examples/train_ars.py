"""Trains a small linear load-shedding policy with Augmented Random Search (ARS V2-t, Mania et
al. 2018) in plain numpy, on fidvr's vector environment.

The policy: ``action = clip(1 + W x, -1, 1)`` with ``x`` the observation normalized by running
statistics (ARS V2), so ``W = 0`` sheds nothing. Every iteration draws ``--directions``
perturbations ``delta``, runs ``W + nu delta`` and ``W - nu delta`` side by side on the two
sub-environments of a :class:`fidvr.FidvrVectorEnv` (stepped on two Rust threads), and moves
``W`` along the best directions' reward differences.

    python examples/train_ars.py --iterations 20 --out ars-policy.npz
    python examples/train_ars.py --scenario train --iterations 50   # a training scenario per iteration
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import fidvr


class RunningStat:
    """Welford's running mean and variance of the observations (ARS V2's normalization)."""

    def __init__(self, n: int) -> None:
        self.count = 0
        self.mean = np.zeros(n)
        self.m2 = np.zeros(n)

    def push(self, x: np.ndarray) -> None:
        self.count += 1
        d = x - self.mean
        self.mean += d / self.count
        self.m2 += d * (x - self.mean)

    def inv_std(self) -> np.ndarray:
        if self.count < 2:
            return np.ones_like(self.mean)
        std = np.sqrt(self.m2 / (self.count - 1))
        return 1.0 / np.maximum(std, 1e-2)


def act(w: np.ndarray, obs: np.ndarray, mean: np.ndarray, inv_std: np.ndarray) -> np.ndarray:
    return np.clip(1.0 + w @ ((obs - mean) * inv_std), -1.0, 1.0)


def paired_episodes(venv, scenario, w_plus, w_minus, mean, inv_std, stats=None):
    """Total rewards of ``w_plus`` on sub-environment 0 and ``w_minus`` on 1, same scenario."""
    obs, _ = venv.reset(options={"scenario": scenario})
    weights = (w_plus, w_minus)
    totals = np.zeros(2)
    done = np.zeros(2, dtype=bool)
    while not done.all():
        actions = np.stack([act(weights[i], obs[i], mean, inv_std) for i in range(2)])
        if stats is not None:
            for i in range(2):
                if not done[i]:
                    stats.push(obs[i])
        obs, rewards, terminated, truncated, _ = venv.step(actions)
        # A sub-environment that finished is reset by the next step (next-step autoreset):
        # what it does after its episode is not counted.
        totals += np.where(done, 0.0, rewards)
        done |= terminated | truncated
    return totals


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="train/pf1/bus3", help="a scenario id, or 'train' to draw one per iteration")
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--directions", type=int, default=8)
    ap.add_argument("--top", type=int, default=4, help="best directions used in the update")
    ap.add_argument("--nu", type=float, default=0.02, help="perturbation scale")
    ap.add_argument("--step-size", type=float, default=0.01)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", help="write W and the normalization here (.npz)")
    args = ap.parse_args()

    rng = np.random.default_rng(args.seed)
    venv = fidvr.FidvrVectorEnv(num_envs=2, scenario="train/pf1/bus3", num_threads=2)
    n_obs = venv.single_observation_space.shape[0]
    n_act = venv.single_action_space.shape[0]
    w = np.zeros((n_act, n_obs))
    stats = RunningStat(n_obs)
    ids = fidvr.scenario_ids("train")
    started = time.perf_counter()
    for it in range(1, args.iterations + 1):
        scenario = args.scenario if args.scenario != "train" else ids[rng.integers(len(ids))]
        mean, inv_std = stats.mean.copy(), stats.inv_std()
        deltas = rng.standard_normal((args.directions, n_act, n_obs))
        rewards = np.array(
            [
                paired_episodes(venv, scenario, w + args.nu * d, w - args.nu * d, mean, inv_std, stats)
                for d in deltas
            ]
        )
        best = np.argsort(-rewards.max(axis=1))[: args.top]
        sigma = rewards[best].std() or 1.0
        step = (rewards[best, 0] - rewards[best, 1])[:, None, None] * deltas[best]
        w += args.step_size / (args.top * sigma) * step.sum(axis=0)
        current = paired_episodes(venv, scenario, w, w, stats.mean, stats.inv_std())[0]
        print(
            f"iteration {it}/{args.iterations} on {scenario}: perturbed mean {rewards.mean():.1f}, "
            f"policy {current:.1f} ({time.perf_counter() - started:.1f} s)",
            flush=True,
        )
    if args.out:
        np.savez(args.out, w=w, mean=stats.mean, inv_std=stats.inv_std())
        print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
