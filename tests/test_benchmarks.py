"""The benchmark (and experiment) scripts run end to end on a minimal budget and print their tables
(their figures are measured with the full budgets, never here: speed and rates are benchmarks, not
tests)."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from experiments import network_speed

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    ("script", "args", "expected"),
    [
        ("benchmarks/env.py", ["--steps", "2", "--vector-steps", "2"], ["AsyncVectorEnv", "2 worker(s):"]),
        ("benchmarks/objects.py", ["--sets", "procedural44", "--objects", "1"], ["build time / object, s"]),  # CoACD
        ("benchmarks/primitive.py", ["--pokes", "1", "--objects", "mug_00"], ["| mug | uniform | 1 |", "| **all** |"]),
        ("benchmarks/scripted_baseline.py", ["--episodes", "1", "--tasks", "cube-planar"], ["cube-planar"]),
        (
            "benchmarks/solvability.py",
            ["--tasks", "cube-planar", "--cube-episodes", "1", "--k", "4"],
            ["| **overall** | 1 |"],
        ),
        (
            "experiments/network_speed.py",
            ["--nets", "small", "--points", "64", "--batch-size", "4", "--updates", "1", "--repeats", "1"],
            ["| small | 64 + 64 |"],
        ),
        (
            "experiments/pool_speed.py",
            ["--shape", "4", "50", "8", "--repeats", "1", "--updates", "0"],
            ["MaxPool forward + backward: sign(x - max) + 1"],
        ),
        (
            "experiments/mish_speed.py",
            ["--rows", "64", "--width", "8", "--updates", "0"],
            ["forward + backward: nn.Mish"],
        ),
    ],
    ids=lambda v: v if isinstance(v, str) else None,
)
@pytest.mark.slow
def test_benchmark_runs_and_prints_its_table(script, args, expected, tmp_path):
    # the package from this checkout whether installed or not; none of these scripts renders
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])))
    out = subprocess.run(
        [sys.executable, str(REPO / script), *args],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    for text in expected:
        assert text in out.stdout, f"{script}: {text!r} not in its output:\n{out.stdout[-2000:]}"


@pytest.mark.parametrize("net", ["tiny", "small"])
def test_network_speed_times_one_update_two_ways(net):
    """The ratio network_speed.py reports compares two ways of computing the SAME update: from the same
    weights and noise, HACMan's structure as written and the fast path give the same losses and the
    same weights after a critic and an actor step (to float32 rounding: the sums run in another order)."""
    bench = network_speed
    batch, next_batch = (bench.real_batch("PoseAlignCubePlanar-v0", 64, 4, seed) for seed in (0, 1))
    learners = [bench.Learner(net, 64, seed=3) for _ in range(2)]
    losses = []
    for learner, fast in zip(learners, (False, True)):
        torch.manual_seed(7)  # the target policy's smoothing noise
        losses.append(learner.update(batch, next_batch, True, fast, contextlib.nullcontext))
    (critic_plain, actor_plain), (critic_fast, actor_fast) = losses
    assert critic_fast == pytest.approx(critic_plain, rel=1e-5)
    assert actor_fast == pytest.approx(actor_plain, rel=1e-5)
    for module in ("actor", "qf"):
        plain, fast = (getattr(x, module).state_dict() for x in learners)
        for name in plain:
            torch.testing.assert_close(fast[name], plain[name], rtol=1e-5, atol=1e-6, msg=f"{module}.{name}")
    # and the update moved the weights (a path that skipped its step would not)
    fresh = bench.Learner(net, 64, seed=3)
    moved = [not torch.equal(p, q) for p, q in zip(fresh.actor.parameters(), learners[1].actor.parameters())]
    assert any(moved)


@pytest.mark.slow
def test_gpu_check_runs_end_to_end_in_its_cpu_mode(tmp_path):
    """benchmarks/gpu_check.py, the prepared device check, at toy sizes on the CPU: every section
    runs and writes its figures, so that the script is ready the day a GPU is lent."""
    import json

    out = tmp_path / "gpu"
    subprocess.run([sys.executable, "benchmarks/gpu_check.py", "--device", "cpu", "--tiny", "--agents", "hacman",
                    "--out", str(out)], check=True, capture_output=True, cwd=REPO, timeout=900)  # fmt: skip
    report = json.loads((out / "gpu_check.json").read_text())
    assert {"versions", "updates", "backbone_compile", "env", "training", "determinism"} <= set(report)
    assert {r["precision"] for r in report["updates"]} == {"fp32", "tf32", "bf16"}
    assert all(r["updates_per_s"] > 0 for r in report["updates"])
    assert report["env"][0]["env_steps_per_s"] > 0
    assert report["training"]["env_steps_per_s"] > 0 and report["training"]["bottleneck"] in ("envs", "learner")
    assert report["determinism"]["identical"] is True


def test_alternate_update_ms_times_the_variants_in_turn_and_keeps_each_ones_fastest(monkeypatch):
    """pool_speed's and mish_speed's ratios rest on it: the variants alternate round by round (so that
    each sees the same machine state), each run under its own variant only, the agent module as it
    was afterwards, and the result in the variants' order."""
    from benchmarks import policy_speed

    calls = []

    @contextlib.contextmanager
    def marked(agent, label):
        agent.marker = label
        try:
            yield
        finally:
            del agent.marker

    def fake_update_ms(agent, args, updates):
        calls.append(agent.marker)
        return {"slow": 10.0, "fast": 4.0}[agent.marker] - len(calls), updates

    monkeypatch.setattr(policy_speed, "update_ms", fake_update_ms)
    variants = {"slow": lambda agent: marked(agent, "slow"), "fast": lambda agent: marked(agent, "fast")}
    out = policy_speed.alternate_update_ms("hysac", variants, updates=2, rounds=3)
    assert calls == ["slow", "fast"] * 3
    assert list(out) == ["slow", "fast"] and out == {"slow": 10.0 - 5, "fast": 4.0 - 6}
    assert not hasattr(policy_speed.load_agent("hysac"), "marker")
