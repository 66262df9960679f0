"""Final success of the finished learning runs, measured on many more episodes than the runs' own
evaluations.

The runs evaluate every 5k env steps on 20 (cube) or 32 (per split) episodes: enough for a learning
curve, not to tell 0.85 from 0.95 (the 95 % interval of 17/20 is [0.64, 0.95]). This loads each
finished run's final model (``runs/{env_id}__{agent}__{seed}__*/{agent}.cleanrl_model``, the newest
folder of each (agent, seed), as ``learning.py --collect`` reads them) and evaluates the
deterministic policy with the agent's own ``--load-model PATH --eval-only --eval-episodes N``, so
the figure is that of the file a user runs. Episodes use the fixed reset seeds 100000 + episode,
spread over each split's objects in blocks: on the one-object cube set the first 20 are the runs'
own last evaluation, episode for episode; on a set of many objects the blocks change with the
number of episodes, and so do the episodes. Prints per run and per agent (seeds pooled) the success rate with its Wilson 95 %
interval and the mean final distance, and writes ``runs/final_eval_<env_id>.json``.

Each evaluated run's episodes are also merged into the committed ledger
``docs/results/final_eval_<env_id>.json`` (one record per agent, seed, precision and number of
episodes; a new evaluation replaces the old one), and the pooled figures are over the ledger's
records of the requested agents and seeds, per agent and precision (a model evaluates in the
precision it learned in, bf16 or fp32; the same seed in both is two runs, not two seeds): a seed
whose run folder is gone (runs/ does not outlive its machine) is pooled from its recorded episodes.

    python benchmarks/final_eval.py --env-id PoseAlignCubePlanar-v0 --episodes 200
    python benchmarks/final_eval.py --env-id PoseAlignPlanar-v0 --agents hacman hysac --episodes 96
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
from pathlib import Path

import numpy as np

from benchmarks import learning
from benchmarks.common import HYBRID_AGENTS as AGENTS
from benchmarks.common import (
    ROOT,
    in_scratch_folder,
    load_agent,
    read_ledger,
    run_key,
    saved_args,
    wilson_interval,  # here too: table1.py and the tests take it from this module
    write_ledger,
)
from nonprehensile_rl.cli import parse_args
from nonprehensile_rl.evaluation import SPLITS


def evaluate_model(agent_name: str, model: Path, episodes: int, threads: int, mode: str = "deterministic") -> dict:
    """{split: {"success": [0/1 per episode], "distance": [m per episode], "objects": [name per
    episode]}} of one saved model, through the agent's own --eval-only (in a scratch folder);
    ``mode``: the agent's --eval-mode, "deterministic" or "stochastic"."""
    agent = load_agent(agent_name, AGENTS)
    # absolute: the evaluation runs in a scratch folder, where a relative path names nothing
    argv = ["--load-model", str(Path(model).resolve()), "--eval-only", "--eval-episodes", str(episodes)]
    argv += ["--torch-threads", str(threads), "--eval-mode", mode]
    args = parse_args(agent.Args, argv)
    with in_scratch_folder(), contextlib.redirect_stdout(io.StringIO()):
        ((_, results),) = agent.train(args)["eval"]
    return {split: {k: r[k] for k in ("success", "distance", "objects")} for split, r in results.items()}


def summarise(success: list[float], distance: list[float]) -> dict:
    """Success rate, its Wilson 95 % interval, mean final distance (m), episodes."""
    k, n = round(sum(success)), len(success)
    lo, hi = wilson_interval(k, n)
    return {"success": k / n, "lo": lo, "hi": hi, "distance": float(np.mean(distance)), "episodes": n}


def category_rates(runs: list[dict], splits: list[str]) -> dict:
    """{"agent (precision)": {split: {category: (success rate, episodes)}}}, seeds pooled; an
    object's category is its name without the instance number (``mug_00`` -> ``mug``)."""
    rates: dict = {}
    for r in runs:
        for split in splits:
            res = r["splits"].get(split)
            if res is None:
                continue
            cats = rates.setdefault(f"{r['agent']} ({r['precision']})", {}).setdefault(split, {})
            for name, ok in zip(res["objects"], res["success"]):
                cats.setdefault(name.rsplit("_", 1)[0], []).append(ok)
    return {
        agent: {split: {c: (float(np.mean(v)), len(v)) for c, v in sorted(cats.items())} for split, cats in per.items()}
        for agent, per in rates.items()
    }


def ledger_path(env_id: str) -> Path:
    """The committed per-episode record of the final evaluations of ``env_id`` (module doc)."""
    return ROOT / "docs" / "results" / f"final_eval_{env_id}.json"


def merge_runs(kept: list[dict], new: list[dict]) -> list[dict]:
    """The ledger's runs after an evaluation: a new run replaces the kept one of the same agent,
    seed, precision and number of episodes; sorted by agent (``AGENTS``), precision, seed, then
    episodes."""
    key = lambda r: (*run_key(r), r["episodes"])  # noqa: E731
    merged = {key(r): r for r in kept} | {key(r): r for r in new}
    return sorted(
        merged.values(), key=lambda r: (AGENTS.index(r["agent"]), r["precision"], r["seed"], r["episodes"])
    )


def model_precision(agent_name: str, model: Path) -> str:
    """'bf16' or 'fp32': the precision a saved model learned in, which its evaluation also uses."""
    return "bf16" if saved_args(load_agent(agent_name, AGENTS), model).bf16 else "fp32"


def cell(s: dict) -> str:
    return f"{s['success']:.3f} [{s['lo']:.2f}, {s['hi']:.2f}]"


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env-id", default="PoseAlignCubePlanar-v0")
    parser.add_argument("--agents", nargs="+", default=list(AGENTS), choices=AGENTS)
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    parser.add_argument("--episodes", type=int, default=200, help="evaluation episodes per split and run")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1: beside learning runs)")
    a = parser.parse_args()
    if a.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {a.episodes}")

    runs, skipped = [], []
    for agent in a.agents:
        for seed in a.seeds:
            folder = learning.run_folder(a.env_id, agent, seed)
            model = folder / f"{agent}.cleanrl_model" if folder is not None else None
            if model is None or not model.is_file():
                skipped.append((agent, seed))
                continue
            per_split = evaluate_model(agent, model, a.episodes, a.threads)
            precision = model_precision(agent, model)
            record = {"agent": agent, "seed": seed, "precision": precision, "episodes": a.episodes, "run": folder.name}
            record["machine"] = learning.machine()  # the CPU kind decides the precision (README)
            runs.append({**record, "splits": per_split})
            row = " | ".join(
                cell(summarise(per_split[s]["success"], per_split[s]["distance"])) for s in SPLITS if s in per_split
            )
            print(f"{agent} seed {seed} ({precision}): {row}", flush=True)
    ledger = ledger_path(a.env_id)
    book = read_ledger(ledger, a.env_id)
    book["runs"] = merge_runs(book["runs"], runs)
    if runs:
        write_ledger(ledger, book)
    evaluated = {run_key(r) for r in runs}
    recorded = [
        r
        for r in book["runs"]
        if r["agent"] in a.agents and r["seed"] in a.seeds and r["episodes"] == a.episodes
        and run_key(r) not in evaluated
    ]
    for r in recorded:
        print(f"{r['agent']} seed {r['seed']} ({r['precision']}): from the ledger ({r['run']})")
    runs = merge_runs(recorded, runs)
    pooled = {(r["agent"], r["seed"]) for r in runs}
    left_out = [f"{agent} {seed}" for agent, seed in skipped if (agent, seed) not in pooled]
    if left_out:
        print(f"no final model (not finished) and none in the ledger, left out: {', '.join(left_out)}")
    if not runs:
        raise SystemExit(f"no finished run of {a.env_id} for {a.agents} in {ROOT / 'runs'} or {ledger}")

    splits = [s for s in SPLITS if any(s in r["splits"] for r in runs)]
    print(f"\n{a.env_id}: deterministic success [Wilson 95 %], {a.episodes} episodes per split and seed\n")
    print("| agent | precision | seeds | " + " | ".join(splits) + " | final distance (train) |")
    print("|---|---|---|" + "---|" * len(splits) + "---|")
    summary = {"env_id": a.env_id, "episodes": a.episodes, "runs": runs, "agents": {}}
    for agent, precision in dict.fromkeys((r["agent"], r["precision"]) for r in runs):
        mine = [r for r in runs if (r["agent"], r["precision"]) == (agent, precision)]
        pooled = {
            s: summarise(
                [x for r in mine for x in r["splits"][s]["success"]],
                [x for r in mine for x in r["splits"][s]["distance"]],
            )
            for s in splits
        }
        summary["agents"][f"{agent} ({precision})"] = {"seeds": [r["seed"] for r in mine], **pooled}
        cells = " | ".join(cell(pooled[s]) for s in splits)
        print(f"| {agent} | {precision} | {len(mine)} | {cells} | {100 * pooled['train']['distance']:.1f} cm |")
    by_category = category_rates(runs, splits)
    if any(len(cats) > 1 for per_split in by_category.values() for cats in per_split.values()):
        print("\nper category (seeds pooled): success (episodes)")
        for agent, per_split in by_category.items():
            for split, cats in per_split.items():
                print(f"{agent} {split}: " + ", ".join(f"{c} {v:.2f} ({n})" for c, (v, n) in cats.items()))
        summary["by_category"] = by_category
    out = ROOT / "runs" / f"final_eval_{a.env_id}.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(summary, indent=1))
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
