"""A refactor changes no number: the first losses of a short run of every agent, pinned.

``tests/pinned_losses.json`` holds, per agent, every logged value of the first gradient updates of
a short run (the CPU test setting of conftest.small_args, float32, one torch thread; DiffSAC on
InvertedPendulum-v5) and the CPU kind and torch version they were recorded with. On the same CPU
kind and torch version a run must give them bit for bit; elsewhere within 1e-4 relative, since
another CPU's float32 kernels round differently (a change of the algorithm or of the order of the
random draws moves the values far more). A change that means to change the numbers regenerates the
file, ``python tests/test_pinned_losses.py``, and says why in its commit.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import tempfile
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))  # conftest, when run as a script
from conftest import load_agent, small_args  # noqa: E402

from benchmarks.common import cpu_name  # noqa: E402

PINS = Path(__file__).with_name("pinned_losses.json")
AGENTS = ("hacman", "hysac", "diff_hysac", "con_hysac", "hybrid_diff_td3", "hybrid_con_td3", "diffsac")
UPDATES = 8  # pinned per agent


def short_run(name: str) -> list[dict]:
    """The first UPDATES update records of a short float32 run of agent ``name`` (in a scratch folder)."""
    agent = load_agent(name)
    if name == "diffsac":
        args = dataclasses.replace(
            agent.Args(), env_id="InvertedPendulum-v5", total_timesteps=120, learning_starts=100, batch_size=32,
            hidden_dim=16, diffusion_steps=3, eval_every=0, eval_episodes=1, log_every=10, torch_threads=1, cuda=False,
        )  # fmt: skip
    else:
        args = small_args(agent, total_timesteps=100, learning_starts=50, utd=0.2, bf16=False, eval_episodes=1)
    cwd = os.getcwd()
    with tempfile.TemporaryDirectory() as scratch:
        os.chdir(scratch)
        try:
            losses = agent.train(args)["losses"]
        finally:
            os.chdir(cwd)
    assert len(losses) >= UPDATES, f"{name}: only {len(losses)} updates"
    return losses[:UPDATES]


def machine() -> dict:
    return {"cpu": cpu_name(), "torch": torch.__version__}


@pytest.mark.slow
@pytest.mark.parametrize("name", AGENTS)
def test_first_losses_are_the_pinned_ones(name):
    pins = json.loads(PINS.read_text())
    pinned, got = pins["agents"][name], short_run(name)
    if pins["machine"] == machine():
        assert got == pinned  # bit for bit
        return
    assert [r.keys() for r in got] == [r.keys() for r in pinned]
    for g, p in zip(got, pinned):
        for key, value in p.items():
            assert math.isclose(g[key], value, rel_tol=1e-4, abs_tol=1e-7), (name, g["update"], key, g[key], value)


if __name__ == "__main__":
    PINS.write_text(json.dumps({"machine": machine(), "agents": {n: short_run(n) for n in AGENTS}}, indent=1) + "\n")
    print(f"wrote {PINS}")
