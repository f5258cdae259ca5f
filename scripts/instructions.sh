#!/usr/bin/env bash
# Instructions per episode, by function, for the two benchmark workloads (the plain 10 s
# 300-bus run, `sim-core/examples/episode.rs`, and the FIDVR episode,
# `sim-core/examples/fidvr_profile.rs`), counted by valgrind's cachegrind. Wall times on a
# shared VM swing by 30 % between runs; instruction counts are the same on every run, so a
# change that saves work shows at once (it is not the speed: a cache miss or a division costs
# more than an add; confirm a gain with the criterion benches).
#
# Each workload runs with 1 and with 3 episodes; the difference, halved, is one episode
# without the setup (reading the case, power flow, factorization).
#
# Usage: scripts/instructions.sh            (about a minute; needs valgrind and python3)
set -euo pipefail
cd "$(dirname "$0")/.."
for tool in valgrind python3; do
    command -v "$tool" >/dev/null || { echo "$tool is not installed" >&2; exit 1; }
done
cargo build --release --locked -p sim-core --example episode --example fidvr_profile >&2
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
for example in episode fidvr_profile; do
    for n in 1 3; do
        valgrind --tool=cachegrind --cache-sim=no --cachegrind-out-file="$work/$example-$n.out" \
            "target/release/examples/$example" "$n" >"$work/$example-$n.log" 2>&1 ||
            { cat "$work/$example-$n.log" >&2; exit 1; }
    done
done
python3 - "$work" <<'EOF'
import collections, re, sys

def per_function(path):
    """Instructions (Ir) per function name in a cachegrind output file, and the total."""
    counts = collections.Counter()
    fn, total = None, 0
    with open(path) as f:
        for line in f:
            if line.startswith("fn="):
                fn = line[3:].strip()
            elif line.startswith("summary:"):
                total = int(line.split()[1])
            elif line[:1].isdigit() and fn is not None:
                parts = line.split()
                if len(parts) >= 2:
                    counts[fn] += int(parts[1])
    return counts, total

def short(name):
    """`sim_core::sparse_lu::partial::<impl sim_core::sparse_lu::SparseLu<T>>::solve_partial_into`
    -> `SparseLu::solve_partial_into`."""
    name = name.split("<impl ")[-1]
    while True:
        stripped = re.sub(r"<[^<>]*>", "", name)
        if stripped == name:
            break
        name = stripped
    parts = [p for p in name.replace(">", "").split("::") if p]
    return "::".join(parts[-2:])

work = sys.argv[1]
for example, what in [("episode", "plain 10 s 300-bus run"), ("fidvr_profile", "FIDVR episode")]:
    (one, one_total), (three, three_total) = (
        per_function(f"{work}/{example}-1.out"),
        per_function(f"{work}/{example}-3.out"),
    )
    episode = {k: (three[k] - one.get(k, 0)) / 2 for k in three}
    total = (three_total - one_total) / 2
    print(f"{what} ({example}): {total / 1e6:.1f} M instructions per episode")
    for name, v in sorted(episode.items(), key=lambda kv: -kv[1])[:8]:
        print(f"  {v / 1e6:7.1f} M  {100 * v / total:5.1f} %  {short(name)}")
EOF
