"""The learner's update rate per agent at the CPU preset, for one or more checkouts of this project
measured in one run, against the arithmetic it does and this core's matrix-product rate.

For every point-cloud agent and precision (float32, and bf16 where the CPU computes it natively),
each checkout's own ``agents/<agent>.py`` runs a short ``--preset cpu`` training run (tiny net,
200 + 200 points, batch 64, one torch thread) in a fresh process whose ``PYTHONPATH`` is that
checkout, so that a commit before a change (``git worktree add /tmp/base <commit>``) and the
change itself are timed side by side. The checkouts alternate within every round, and of
``--rounds`` rounds the fastest is kept.

A figure is the CPU time of the learner's thread (``time.thread_time``) per update, from
``Run.updates`` (batch sampling, target maps, critic update, the actor update at the agent's
policy frequency, temperatures, Polyak), the mean over the fastest cycle of ``policy_frequency``
updates after ``--warmup`` updates: on a shared machine the thread's CPU time is what the update
costs an undisturbed core, where wall time also counts the other processes. updates/s is its
inverse.

With ``--gemm``, for the last checkout (which must be the one this script runs from) also:
- GFLOP per update: 2 m k n over every matrix product the update runs (averaged over its updates);
- achieved GFLOP/s: those GFLOP over the update's CPU time;
- matmul share and matmul GFLOP/s: the matrix products' share of the update's time in an operator
  profile (``benchmarks/update_profile.py``) and the GFLOP over that share of the update's time;
- GEMM GFLOP/s: this core's rate on the update's own products, every (m, k, n), dtype and layout
  that the update runs, each timed alone as torch.mm and as oneDNN's linear, the faster kept
  (``update_profile.gemm_ms``), and matmul / GEMM the ratio of the two rates.

    nice -n 10 python benchmarks/learner_speed.py --checkouts /tmp/base . --labels before after --gemm \\
        --ledger docs/results/learner_speed.json
    python benchmarks/learner_speed.py --agents hysac --precision bf16 --checkouts /tmp/before /tmp/after

Prints a markdown table; ``--ledger`` writes it as a results-page ledger.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

from benchmarks.common import AGENT_NAMES, HYBRID_AGENTS, cpu_name, write_ledger

CHILD = r"""
import contextlib, dataclasses, io, json, sys, time
import numpy as np
import torch
torch.set_num_threads(1)
from benchmarks.common import in_scratch_folder, load_agent
from nonprehensile_rl import run as run_module
from nonprehensile_rl.cli import parse_args

name, precision, updates, warmup = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
times, original = [], run_module.Run.updates
def timed(self):
    for n in original(self):
        t0 = time.thread_time()
        yield n
        times.append(time.thread_time() - t0)
run_module.Run.updates = timed
agent = load_agent(name)
args = parse_args(agent.Args, ["--preset", "cpu", "--bf16" if precision == "bf16" else "--no-bf16"])
args = dataclasses.replace(args, learning_starts=2 * args.batch_size, total_timesteps=2 * args.batch_size + 4,
                           utd=(updates + warmup) / 4, eval_every=0, eval_episodes=1, log_every=10**9,
                           buffer_size=10_000, cuda=False)
with in_scratch_folder(), contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
    agent.train(args)
pf = args.policy_frequency
t = np.array(times[warmup:])[: (len(times) - warmup) // pf * pf].reshape(-1, pf).mean(1)
print(json.dumps({"ms": 1e3 * float(t.min()), "policy_frequency": pf}))
"""


def update_ms(checkout: Path, name: str, precision: str, updates: int, warmup: int) -> float:
    """ms of thread CPU time per update of ``name`` as ``checkout``'s code runs it (a fresh process)."""
    env = {**os.environ, "PYTHONPATH": str(checkout.resolve())}
    out = subprocess.run([sys.executable, "-c", CHILD, name, precision, str(updates), str(warmup)], env=env,
                         cwd=checkout, capture_output=True, text=True, check=True)  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])["ms"]


def main():
    from nonprehensile_rl.cli import native_bf16

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--agents", nargs="+", default=list(HYBRID_AGENTS))
    parser.add_argument("--precision", nargs="+", default=["fp32", "bf16"] if native_bf16() else ["fp32"],
                        choices=["fp32", "bf16"])  # fmt: skip
    parser.add_argument("--checkouts", nargs="+", type=Path, default=[Path(".")],
                        help="checkouts of this project timed side by side: the first is 'before', the last 'after'")  # fmt: skip
    parser.add_argument("--labels", nargs="+", default=None, help="a column name per checkout (default: its path)")
    parser.add_argument("--updates", type=int, default=16, help="timed updates per run (after --warmup)")
    parser.add_argument("--warmup", type=int, default=4)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--gemm", action="store_true", help="GFLOP, profile and GEMM rate of the last checkout")
    parser.add_argument("--ledger", type=Path, default=None, help="write the table as a results-page ledger")
    a = parser.parse_args()
    labels = a.labels or [str(c) for c in a.checkouts]
    if len(labels) != len(a.checkouts):
        parser.error("--labels: one per checkout")
    best: dict[tuple, float] = {}
    for r in range(a.rounds):
        for precision in a.precision:
            for name in a.agents:
                for c, label in zip(a.checkouts, labels):
                    ms = update_ms(c, name, precision, a.updates, a.warmup)
                    best[(name, precision, label)] = min(best.get((name, precision, label), float("inf")), ms)
                    print(f"round {r + 1}: {name} {precision} {label}: {ms:.1f} ms", flush=True)
    profiles = {}
    if a.gemm:  # in this process: the code of this checkout, which must be the last one
        import torch

        from benchmarks.update_profile import gemm_ms, profile_agent

        torch.set_num_threads(1)
        for precision in a.precision:
            for name in a.agents:
                p = profile_agent(name, precision, 8)
                profiles[(name, precision)] = (p, gemm_ms(p["shapes"]))
    columns = ["agent", "precision", *(f"updates/s, {label}" for label in labels), "ratio"]
    if a.gemm:
        columns += ["GFLOP / update", "achieved GFLOP/s", "matmul share", "matmul GFLOP/s",
                    "GEMM GFLOP/s, the update's shapes alone", "matmul / GEMM"]  # fmt: skip
    rows = []
    for precision in a.precision:
        for name in a.agents:
            ms = [best[(name, precision, label)] for label in labels]
            row = {"agent": AGENT_NAMES[name], "precision": precision,
                   **{f"updates/s, {label}": f"{1e3 / t:.2f}" for label, t in zip(labels, ms)},
                   "ratio": f"{ms[0] / ms[-1]:.2f}x"}  # fmt: skip
            if a.gemm:
                p, alone = profiles[(name, precision)]
                gflop, share = p["flop"] / 1e9, p["categories"]["matmul"]
                rate = gflop / (share * ms[-1]) * 1e3  # the profile's matmul share of the update's CPU time
                row |= {"GFLOP / update": f"{gflop:.2f}", "achieved GFLOP/s": f"{gflop / ms[-1] * 1e3:.0f}",
                        "matmul share": f"{100 * share:.0f} %", "matmul GFLOP/s": f"{rate:.0f}",
                        "GEMM GFLOP/s, the update's shapes alone": f"{gflop / alone * 1e3:.0f}",
                        "matmul / GEMM": f"{100 * rate / (gflop / alone * 1e3):.0f} %"}  # fmt: skip
            rows.append(row)
    machine = f"{cpu_name()}, {os.cpu_count()} cores, shared"
    print(f"\n{machine}; fastest of {a.rounds} rounds\n")
    print("| " + " | ".join(columns) + " |\n|" + "---|" * len(columns))
    for row in rows:
        print("| " + " | ".join(str(row[c]) for c in columns) + " |")
    if a.ledger:
        write_ledger(a.ledger, {"env_id": None, "kind": "table",
                                "title": "The learner's update rate against the CPU's limit, before and after",
                                "command": "python " + " ".join([Path(sys.argv[0]).as_posix(), *sys.argv[1:]]),
                                "budget": f"--preset cpu (tiny net, 200 + 200 points, batch 64, one torch thread); "
                                          f"{a.updates} updates after {a.warmup} per run, thread CPU time of the "
                                          f"fastest policy-frequency cycle, fastest of {a.rounds} alternating rounds",
                                "machine": machine, "precision": ", ".join(a.precision), "columns": columns,
                                "runs": rows})  # fmt: skip


if __name__ == "__main__":
    main()
