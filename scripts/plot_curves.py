"""Success vs env steps of the reference agents, read from their TensorBoard runs or a ledger.

The input is a folder of TensorBoard runs or a ledger file (``docs/results/learning_<env_id>.json``,
written by ``benchmarks/learning.py --collect``; its records' evaluation series). Every run folder
``runs/{env_id}__{exp_name}__{seed}__{time}`` is one seed of one agent; the
curves are the mean over seeds with a band of one standard deviation (min-max with fewer
than 3 seeds), on a common grid of env steps; a run counts only up to its own last step, so
a seed still running is averaged in as far as it has got. Reference levels: the scripted
planar pusher (0.81 on cube-planar, 0.47 on PoseAlignPlanar-v0's train objects; README) and a
uniformly random policy (measured by
``benchmarks/learning.py --random-baseline``, or given with --random).

    python scripts/plot_curves.py runs --env-id PoseAlignCubePlanar-v0 --out runs/learning_cube_planar.png
    python scripts/plot_curves.py runs --tag charts/success_rate     # training episodes instead of evaluation
    python scripts/plot_curves.py docs/results/learning_PoseAlignPlanar-v0.json --env-id PoseAlignPlanar-v0
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np

from benchmarks.common import HYBRID_AGENTS, read_ledger  # the ledgers' one reader

SCRIPTED = {"PoseAlignCubePlanar-v0": 0.81, "PoseAlignPlanar-v0": 0.47, "PoseAlign6D-v0": 0.12}  # README, package 0.2.0
"""The scripted pusher's success on each task's train objects (README, benchmarks/scripted_baseline.py
--episodes 100: cube-planar, planar-train and, for 6D, all-objects-6d)."""


def read_scalars(run: Path, tag: str) -> tuple[np.ndarray, np.ndarray]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run), size_guidance={"scalars": 0})
    acc.Reload()
    if tag not in acc.Tags()["scalars"]:
        return np.zeros(0), np.zeros(0)
    events = acc.Scalars(tag)
    steps = np.array([e.step for e in events], float)
    values = np.array([e.value for e in events], float)
    order = np.argsort(steps, kind="stable")  # a resumed run appends to the same folder
    steps, values = steps[order], values[order]
    last = np.r_[steps[1:] != steps[:-1], True]  # keep the last value written at each step
    return steps[last], values[last]


def collect(root: Path, env_id: str, tag: str) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """{agent: [(steps, values) per seed]}; of several folders of one (agent, seed), e.g. a run
    restarted from scratch, only the newest counts (as in benchmarks/learning.py). The folder names
    do not carry the precision: a plot of both precisions apart is made from the ledger."""
    newest: dict[tuple[str, str], Path] = {}
    for run in (p for p in root.iterdir() if p.is_dir()):
        parts = run.name.split("__")
        if len(parts) < 4 or parts[0] != env_id or not parts[-1].isdigit():
            continue
        key = (parts[1], parts[2])
        if key not in newest or int(parts[-1]) > int(newest[key].name.split("__")[-1]):
            newest[key] = run
    curves = defaultdict(list)
    for (agent, _), run in sorted(newest.items()):
        steps, values = read_scalars(run, tag)
        if len(steps):
            curves[agent].append((steps, values))
    return dict(curves)


def collect_ledger(path: Path, env_id: str, tag: str) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """{curve: [(steps, values) per seed]} from a ledger's records, as ``collect`` gives from
    folders. A ledger keeps one series per run, the deterministic evaluation's success on train.
    A curve is an agent, or where the ledger holds runs in both precisions, an agent in one
    precision ("hacman (fp32)"): a seed run again in the other one is not one more seed."""
    if tag != "eval/train_success_rate":
        raise ValueError(f"tag: a ledger holds only 'eval/train_success_rate', not {tag!r}; read runs/")
    if not Path(path).is_file():  # read_ledger's empty ledger would be a plot of nothing
        raise FileNotFoundError(f"path: no ledger at {path}")
    book = read_ledger(Path(path), env_id)
    both = len({r["precision"] for r in book["runs"]}) > 1
    curves = defaultdict(list)
    for r in book["runs"]:
        if r.get("eval_success"):
            steps, values = np.array(r["eval_success"], float).T
            curves[f"{r['agent']} ({r['precision']})" if both else r["agent"]].append((steps, values))
    return dict(sorted(curves.items()))


def mean_band(runs: list[tuple[np.ndarray, np.ndarray]], points: int = 100):
    """Mean and band over seeds on a common grid up to the longest run; at each grid step only
    the runs that have reached it count (a seed still running is averaged in as far as it
    has got). Band: one standard deviation with >= 3 runs there, else min-max."""
    end = max(s[-1] for s, _ in runs)
    grid = np.linspace(min(s[0] for s, _ in runs), end, points)
    ys = np.stack([np.interp(grid, s, v) for s, v in runs])
    reached = np.stack([grid <= s[-1] + 1e-9 for s, _ in runs])
    mean, lo, hi = np.empty(points), np.empty(points), np.empty(points)
    for j in range(points):
        y = ys[reached[:, j], j]
        mean[j] = y.mean()
        lo[j], hi[j] = (mean[j] - y.std(), mean[j] + y.std()) if len(y) >= 3 else (y.min(), y.max())
    return grid, mean, lo, hi


AGENT_SCRIPTS = {p.stem for p in (Path(__file__).resolve().parents[1] / "agents").glob("*.py")} - {"__init__"}
COLOUR_ORDER = (*HYBRID_AGENTS, *sorted(AGENT_SCRIPTS - set(HYBRID_AGENTS)))
"""The agents in colour order: ``HYBRID_AGENTS``, then the other agents in name order."""


def colour(name: str) -> str:
    """An agent's line colour, the same in every plot: its place in ``COLOUR_ORDER`` in matplotlib's
    default cycle (C9 for a name that is no agent's)."""
    return f"C{COLOUR_ORDER.index(name) % 10}" if name in COLOUR_ORDER else "C9"


def main():
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("root", type=Path, nargs="?", default=Path("runs"), help="runs/ or a ledger")
    parser.add_argument("--env-id", default="PoseAlignCubePlanar-v0")
    parser.add_argument("--tag", default="eval/train_success_rate", help="a scalar tag of the runs")
    parser.add_argument("--random", type=float, default=None, help="the random policy's success (a line)")
    parser.add_argument(
        "--scripted", type=float, default=None, help="the scripted pusher's success (default: README)"
    )
    parser.add_argument(
        "--budget", default="", help="text under the title: env steps, wall time, updates/s, machine"
    )
    parser.add_argument("--out", type=Path, default=Path("runs/learning.png"))
    a = parser.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = (collect_ledger if a.root.is_file() else collect)(a.root, a.env_id, a.tag)
    if not curves:
        raise SystemExit(f"no runs of {a.env_id} with the tag {a.tag!r} under {a.root}")
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, runs in sorted(curves.items()):
        grid, mean, lo, hi = mean_band(runs)
        full = int(sum(st[-1] >= grid[-1] - 1e-9 for st, _ in runs))  # seeds that reach the right end
        partial = f", {full} to {grid[-1] / 1000:.0f}k" if full < len(runs) else ""
        ax.plot(grid, mean, color=colour(name), label=f"{name} ({len(runs)} seed{'s' * (len(runs) > 1)}{partial})")
        ax.fill_between(grid, lo, hi, color=colour(name), alpha=0.2)
        # the band's right end, over the seeds that reach it; benchmarks/learning.py's per-agent
        # block gives the final success over the finished seeds (the same once all have finished)
        print(
            f"{name}: {len(runs)} seed{'s' * (len(runs) != 1)}; at the plot's right end ({grid[-1]:.0f} env steps, {full} seed"
            f"{'s' * (full != 1)} there) {mean[-1]:.2f} [{lo[-1]:.2f}, {hi[-1]:.2f}]"
        )
    scripted = a.scripted if a.scripted is not None else SCRIPTED.get(a.env_id)
    if scripted is not None:
        ax.axhline(scripted, color="k", ls="--", lw=1, label=f"scripted pusher ({scripted:.2f})")
    if a.random is not None:
        ax.axhline(a.random, color="gray", ls=":", lw=1, label=f"random policy ({a.random:.2f})")
    ax.set_xlabel("env steps")
    ax.set_ylabel("success rate" + (" (deterministic evaluation)" if a.tag.startswith("eval/") else ""))
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(a.env_id + (f"\n{a.budget}" if a.budget else ""), fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)  # low 6D curves and high cube curves alike: where it hides least
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=120)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
