#!/usr/bin/env bash
# The baselines' per-scenario results: none, uvls, threshold and mpc on the 36 training and
# 136 test scenarios (rlgc config), as CSV files and the evaluate reports, in one directory.
# Usage: scripts/evaluate-baselines.sh [OUT_DIR]   (default results/baselines; ~12 min on 2 cores)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-results/baselines}
mkdir -p "$out"
cargo build --release --locked -p cli
fidvr=target/release/fidvr
{
    echo "# Baselines on the paper's scenarios (rlgc config)"
    echo
    echo "Command: \`scripts/evaluate-baselines.sh\` at commit $(git rev-parse --short HEAD)."
    echo
} > "$out/README.md"
for set in train test; do
    for policy in none uvls threshold mpc; do
        echo "== $set $policy" >&2
        "$fidvr" evaluate --set "$set" --policy "$policy" --csv "$out/$set-$policy.csv" \
            2>/dev/null > "$out/$set-$policy.txt"
        {
            echo "## $set, $policy"
            echo
            echo '```'
            # The summary lines (counts, MPC times, per operating point).
            sed -n '/config, policy/,$p' "$out/$set-$policy.txt"
            echo '```'
            echo
        } >> "$out/README.md"
    done
done
echo "results in $out" >&2
