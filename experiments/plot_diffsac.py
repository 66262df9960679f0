"""Does DiffSAC's diffusion actor learn like its Gaussian switch? Their learning curves, one plot.

    python experiments/plot_diffsac.py "runs/InvertedPendulum-v5__diffsac_*" --out docs/diffsac_invertedpendulum.png \
        --solved 1000 --title "InvertedPendulum-v5"

Runs are the folders agents/diffsac.py writes, runs/{env_id}__{exp_name}__{seed}__{time}; they are
grouped by exp_name (e.g. diffsac_diffusion, diffsac_gaussian) and each group is drawn as the mean
over its seeds with a min-max band, every seed as a thin line. Left: the deterministic evaluation
(eval/episodic_return); right: the training episodes (charts/episodic_return), smoothed. Beside the
curves, CleanRL's SAC reference returns (docs/reference.md; 1M steps, CleanRL's docs). Prints a
table of the final evaluation per group and the throughput each run logged (SPS, updates/s).
Needs matplotlib (not a dependency of the package: ``pip install matplotlib``).
"""

from __future__ import annotations

import argparse
import glob
import os
from collections import defaultdict

import numpy as np

CLEANRL_SAC = {"Hopper-v4": (2310, 343), "HalfCheetah-v4": (9635, 1424), "Humanoid-v4": (4996, 686)}  # 1M steps


def read_scalars(run_dir: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{tag: (steps, values)} of every scalar in the run's event files (all of them: a resumed run
    appends a second file to the same folder)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: PLC0415

    out: dict[str, dict[int, float]] = defaultdict(dict)
    for path in sorted(glob.glob(os.path.join(run_dir, "events.out.tfevents.*"))):
        acc = EventAccumulator(path, size_guidance={"scalars": 0})
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            for e in acc.Scalars(tag):
                out[tag][e.step] = e.value  # a resumed run rewrites the steps after its checkpoint
    return {tag: (np.array(sorted(d)), np.array([d[s] for s in sorted(d)])) for tag, d in out.items()}


def group_of(run_dir: str) -> tuple[str, str]:
    """(exp_name, seed) from runs/{env_id}__{exp_name}__{seed}__{time}."""
    parts = os.path.basename(run_dir.rstrip("/")).split("__")
    return (parts[1], parts[2]) if len(parts) >= 4 else (parts[0], "?")


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    if len(values) < window:
        return values
    kernel = np.ones(window) / window
    padded = np.concatenate([np.full(window - 1, values[0]), values])
    return np.convolve(padded, kernel, mode="valid")


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="run folders or globs")
    p.add_argument("--out", default="docs/diffsac_curves.png")
    p.add_argument("--title", default="")
    p.add_argument("--solved", type=float, default=None, help="draw a line at this return (e.g. the maximum)")
    p.add_argument("--smooth", type=int, default=10, help="training-episode moving-average window")
    p.add_argument("--note", default="", help="a line under the title (machine, budget)")
    a = p.parse_args()
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    dirs = sorted({d for pattern in a.runs for d in glob.glob(pattern) if os.path.isdir(d)})
    groups: dict[str, list] = defaultdict(list)
    for d in dirs:
        name, seed = group_of(d)
        groups[name].append((seed, read_scalars(d)))
    if not groups:
        raise SystemExit(f"no run folders match {a.runs}")
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8), gridspec_kw={"width_ratios": [1, 1]})
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    print("| run group | seeds | env steps | final eval return (mean +- std over seeds) | per seed | SPS | updates/s |")
    print("|---|---|---|---|---|---|---|")
    for c, (name, runs) in zip(colours, sorted(groups.items())):
        ax = axes[0]
        curves = [r["eval/episodic_return"] for _, r in runs if "eval/episodic_return" in r]
        if curves:
            steps = sorted(set.intersection(*(set(s.tolist()) for s, _ in curves)))
            table = np.array([[dict(zip(s.tolist(), v))[t] for t in steps] for s, v in curves])
            for s, v in curves:
                ax.plot(s, v, color=c, lw=0.6, alpha=0.5)
            ax.plot(steps, table.mean(0), color=c, lw=2, label=f"{name} ({len(curves)} seeds)")
            ax.fill_between(steps, table.min(0), table.max(0), color=c, alpha=0.15)
            final = table[:, -1]
            sps = [r["charts/SPS"][1][-1] for _, r in runs if "charts/SPS" in r]
            ups = [r["charts/updates_per_second"][1][-1] for _, r in runs if "charts/updates_per_second" in r]
            print(f"| {name} | {len(curves)} | {steps[-1]} | {final.mean():.1f} +- {final.std():.1f} | "
                  f"{', '.join(f'{x:.0f}' for x in final)} | {np.mean(sps):.1f} | {np.mean(ups):.1f} |")  # fmt: skip
        ax = axes[1]
        for i, (_, r) in enumerate(runs):
            if "charts/episodic_return" in r:
                s, v = r["charts/episodic_return"]
                ax.plot(s, smooth(v, a.smooth), color=c, lw=1.2, alpha=0.8, label=name if i == 0 else None)
    for ax, what in zip(axes, ("deterministic evaluation", f"training episodes (moving average {a.smooth})")):
        if a.solved is not None:
            ax.axhline(a.solved, color="k", ls="--", lw=0.8, label=f"maximum return {a.solved:g}")
        ax.set_xlabel("env steps")
        ax.set_ylabel("episodic return")
        ax.set_title(what)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
    ref = "CleanRL SAC reference (1M steps): " + ", ".join(f"{k} {m} +- {s}" for k, (m, s) in CLEANRL_SAC.items())
    fig.suptitle(f"{a.title}\n{a.note}" if a.note else a.title)
    fig.text(0.5, 0.005, ref, ha="center", fontsize=8, color="0.3")
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
    fig.savefig(a.out, dpi=110)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
