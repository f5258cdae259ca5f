#!/usr/bin/env bash
# CI of the Python package: a fresh virtual environment in a temporary folder,
# `pip install ./python` (maturin from the package index builds the Rust extension), then the
# tests with pytest. Exits non-zero on any failure.
#
#   bash python/ci.sh            # from anywhere; uses target/release/fidvr when it exists
#
# The tests compare Python episodes with the CLI: with $FIDVR_CLI (a fidvr binary) or the
# repository's target/release/fidvr when present, else with the CLI's recorded numbers
# (FIDVR_CLI=none forces those). Cargo builds into python/target unless CARGO_TARGET_DIR
# says otherwise. python/Cargo.lock pins pyo3 and numpy; it is not enforced with --locked,
# because sim-core's and es-core's own dependencies (path dependencies here) change in the
# root workspace without this lock file.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
repo="$(cd "$here/.." && pwd)"
python="${PYTHON:-python3}"

step() { printf '\n==> %s\n' "$*"; }

tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

step "python: fresh virtual environment ($("$python" --version))"
"$python" -m venv "$tmp/venv"

step "python: pip install ./python"
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$here/target}"
(cd "$repo" && "$tmp/venv/bin/python" -m pip install ./python)
"$tmp/venv/bin/python" -m pip install --quiet pytest gymnasium

if [[ -z "${FIDVR_CLI:-}" && -x "$repo/target/release/fidvr" ]]; then
    export FIDVR_CLI="$repo/target/release/fidvr"
fi
echo "comparing with: ${FIDVR_CLI:-the recorded CLI numbers}"

step "python: pytest"
# Run from the temporary folder so that `import fidvr` is the installed package, not the
# source folder.
cd "$tmp"
"$tmp/venv/bin/python" -m pytest -q -p no:cacheprovider --rootdir "$here" "$here/tests"
