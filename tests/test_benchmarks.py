"""The benchmark scripts run end to end on a minimal budget and print their tables (their figures
are measured with the full budgets, never here: speed and rates are benchmarks, not tests)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    ("script", "args", "expected"),
    [
        ("env.py", ["--steps", "2", "--vector-steps", "2"], ["AsyncVectorEnv", "2 worker(s):"]),
        ("objects.py", ["--sets", "procedural44", "--objects", "1"], ["build time / object, s"]),  # ~6 s (CoACD)
        ("primitive.py", ["--pokes", "1", "--objects", "mug_00"], ["| mug | uniform | 1 |", "| **all** |"]),
        ("scripted_baseline.py", ["--episodes", "1", "--tasks", "cube-planar"], ["cube-planar"]),
        ("solvability.py", ["--tasks", "cube-planar", "--cube-episodes", "1", "--k", "4"], ["| **overall** | 1 |"]),
    ],
    ids=lambda v: v if isinstance(v, str) else None,
)
def test_benchmark_runs_and_prints_its_table(script, args, expected, tmp_path):
    # the package from this checkout whether installed or not; none of these scripts renders
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])))
    out = subprocess.run(
        [sys.executable, str(REPO / "benchmarks" / script), *args],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    for text in expected:
        assert text in out.stdout, f"{script}: {text!r} not in its output:\n{out.stdout[-2000:]}"
