"""Benchmarks of the Python layer (results in python/README.md, "Speed").

1. Python overhead per step: episodes of train/pf1/bus3 with all-ones actions through
   ``FidvrEnv.step`` (and through ``gymnasium.make``'s wrappers); the wall time of the step
   calls minus the time spent inside the Rust step (``FidvrEnv::step``, timed in Rust), per
   step. The median over rounds is reported.
2. Vector environment throughput: environment steps per second of ``FidvrVectorEnv`` with 2
   sub-environments on 2 threads against 1 sub-environment, interleaved rounds, median.
3. The GIL is released: 2 Python threads, each stepping its own ``FidvrEnv``, against 1.
4. The machine's own parallelism at that moment, as a control on a shared machine: 2 separate
   processes, each stepping its own ``FidvrEnv``, against 1 (the best a 2-core run can do
   while other jobs hold cores).

    python benchmarks/bench.py [--rounds N] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import threading
import time

import gymnasium
import numpy as np

import fidvr

SCENARIO = "train/pf1/bus3"


def overhead(env, rounds: int, episodes: int) -> dict:
    """Per-step wall time of the step loop and of the Rust step inside it, µs."""
    inner = env.unwrapped
    ones = np.ones(inner.action_space.shape)
    per_round = []
    for _ in range(rounds):
        wall = 0.0
        inner.reset_counters()
        for _ in range(episodes):
            env.reset(options={"scenario": SCENARIO})
            t0 = time.perf_counter()
            while True:
                _, _, terminated, truncated, _ = env.step(ones)
                if terminated or truncated:
                    break
            wall += time.perf_counter() - t0
        steps = inner.step_count
        rust = inner.rust_step_seconds
        per_round.append(
            {
                "step_us": 1e6 * wall / steps,
                "rust_step_us": 1e6 * rust / steps,
                "overhead_us": 1e6 * (wall - rust) / steps,
            }
        )
    return {k: statistics.median(r[k] for r in per_round) for k in per_round[0]}


def cpu_seconds() -> float:
    """CPU time of this process, all threads."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def machine_busy_seconds() -> float:
    """CPU seconds all processes of the machine have used (from /proc/stat)."""
    with open("/proc/stat") as f:
        fields = [int(x) for x in f.readline().split()[1:]]
    idle = fields[3] + fields[4]
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def vector_throughput(venv, steps: int) -> tuple[float, float, float]:
    """Environment steps per second of wall time and per second of CPU time (autoreset
    included, as a training loop sees it), and the cores other processes kept busy
    meanwhile."""
    ones = np.ones(venv.action_space.shape)
    venv.reset(seed=0, options={"scenario": SCENARIO})
    b0, c0, t0 = machine_busy_seconds(), cpu_seconds(), time.perf_counter()
    for _ in range(steps):
        venv.step(ones)
    wall, cpu = time.perf_counter() - t0, cpu_seconds() - c0
    others = max(0.0, machine_busy_seconds() - b0 - cpu) / wall
    n = steps * venv.num_envs
    return n / wall, n / cpu, others


def threads_throughput(envs, steps: int) -> float:
    """Steps per second of len(envs) Python threads, each stepping its own FidvrEnv."""
    ones = np.ones(envs[0].action_space.shape)

    def run(env):
        env.reset(options={"scenario": SCENARIO})
        for _ in range(steps):
            _, _, te, tr, _ = env.step(ones)
            if te or tr:
                env.reset(options={"scenario": SCENARIO})

    threads = [threading.Thread(target=run, args=(e,)) for e in envs]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return steps * len(envs) / (time.perf_counter() - t0)


def _process_worker(steps: int, ready, go) -> None:
    env = fidvr.FidvrEnv(SCENARIO)
    ones = np.ones(env.action_space.shape)
    env.reset()
    ready.put(os.getpid())
    go.wait()
    for _ in range(steps):
        _, _, te, tr, _ = env.step(ones)
        if te or tr:
            env.reset()


def processes_throughput(n: int, steps: int) -> float:
    """Steps per second of n processes, each stepping its own FidvrEnv."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    ready, go = ctx.Queue(), ctx.Event()
    procs = [ctx.Process(target=_process_worker, args=(steps, ready, go)) for _ in range(n)]
    for p in procs:
        p.start()
    for _ in procs:
        ready.get(timeout=120)
    t0 = time.perf_counter()
    go.set()
    for p in procs:
        p.join()
    if any(p.exitcode != 0 for p in procs):
        raise RuntimeError("a benchmark process failed")
    return steps * n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--episodes", type=int, default=10, help="episodes per overhead round")
    ap.add_argument("--steps", type=int, default=1000, help="steps of 1 environment per throughput round")
    ap.add_argument("--json", help="also write the results here")
    args = ap.parse_args()

    result: dict = {"cores": os.cpu_count(), "load_before": os.getloadavg()}
    raw = fidvr.FidvrEnv(SCENARIO)
    made = gymnasium.make(fidvr.ENV_ID, scenario=SCENARIO)
    result["overhead_raw"] = overhead(raw, args.rounds, args.episodes)
    result["overhead_gymnasium_make"] = overhead(made, args.rounds, args.episodes)

    one = fidvr.FidvrVectorEnv(1, scenario=SCENARIO, num_threads=1)
    two = fidvr.FidvrVectorEnv(2, scenario=SCENARIO, num_threads=2)
    t1, t2 = [], []
    for _ in range(args.rounds):
        t1.append(vector_throughput(one, args.steps))
        t2.append(vector_throughput(two, args.steps // 2))
    # Rounds during which other processes kept less than a tenth of a core busy (this is a
    # shared machine); all rounds when there are none.
    pairs = list(zip(t1, t2))
    clean = [(a, b) for a, b in pairs if a[2] < 0.1 and b[2] < 0.1] or pairs
    result["vector_rounds"] = [
        {"one": a[0], "two": b[0], "others_cores": max(a[2], b[2])} for a, b in pairs
    ]
    result["vector_clean_rounds"] = len(clean) if clean is not pairs else 0
    result["vector_1_env_steps_per_s"] = statistics.median(a[0] for a, _ in clean)
    result["vector_2_envs_steps_per_s"] = statistics.median(b[0] for _, b in clean)
    result["vector_speedup"] = statistics.median(b[0] / a[0] for a, b in clean)
    # Steps per CPU-second of 2 threads against 1: what the threads cost beyond the work
    # itself (2 x this is the speedup on 2 free cores).
    result["vector_cpu_efficiency"] = statistics.median(b[1] / a[1] for a, b in clean)

    envs = [fidvr.FidvrEnv(SCENARIO), fidvr.FidvrEnv(SCENARIO)]
    s1, s2 = [], []
    for _ in range(args.rounds):
        s1.append(threads_throughput(envs[:1], args.steps))
        s2.append(threads_throughput(envs, args.steps // 2))
    result["python_threads_speedup"] = statistics.median(b / a for a, b in zip(s1, s2))

    p1, p2 = [], []
    for _ in range(args.rounds):
        p1.append(processes_throughput(1, args.steps))
        p2.append(processes_throughput(2, args.steps // 2))
    result["processes_speedup"] = statistics.median(b / a for a, b in zip(p1, p2))
    result["load_after"] = os.getloadavg()

    o, m = result["overhead_raw"], result["overhead_gymnasium_make"]
    print(
        f"FidvrEnv.step: {o['step_us']:.1f} µs per step, of which the Rust step {o['rust_step_us']:.1f} µs: "
        f"Python overhead {o['overhead_us']:.2f} µs ({m['overhead_us']:.2f} µs through gymnasium.make's wrappers)"
    )
    print(
        f"FidvrVectorEnv: {result['vector_1_env_steps_per_s']:.0f} env steps/s with 1 environment, "
        f"{result['vector_2_envs_steps_per_s']:.0f} with 2 on 2 threads: {result['vector_speedup']:.2f}x; "
        f"steps per CPU-second, 2 threads against 1: {result['vector_cpu_efficiency']:.3f} "
        f"(median of {result['vector_clean_rounds'] or 'all'} of {len(pairs)} rounds, those with other processes below 0.1 core)"
    )
    print(
        f"two Python threads, each with its own FidvrEnv: {result['python_threads_speedup']:.2f}x one thread (the GIL is released while simulating)"
    )
    print(
        f"control: two processes, each with its own FidvrEnv: {result['processes_speedup']:.2f}x one process (what the machine allows now)"
    )
    print(
        f"{result['cores']} cores; load average {result['load_before'][0]:.2f} before, {result['load_after'][0]:.2f} after"
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
