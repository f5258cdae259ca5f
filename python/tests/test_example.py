"""The numpy ARS example runs (a tiny setting)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "train_ars.py"


def test_ars_example_trains_and_writes_a_policy(tmp_path):
    out = tmp_path / "w.npz"
    r = subprocess.run(
        [sys.executable, str(EXAMPLE), "--iterations", "2", "--directions", "2", "--top", "1", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert "iteration 2/2" in r.stdout
    w = np.load(out)["w"]
    assert w.shape == (46, 154) and np.abs(w).sum() > 0
