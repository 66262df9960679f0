"""Table 1's protocol: the task, the splits, the paper's figures, the budgets, and the episodes every
row is evaluated on (object k of a split in turn, seeds from the split, object and repeat)."""

from __future__ import annotations

import argparse
import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ENV_ID = "PoseAlign6D-v0"
"""Table 1's task: train on the train split with 6D goals."""


SPLITS = ("train", "unseen_instance", "unseen_category")
"""The splits in index order (the protocol's seeds use the index), as ``nonprehensile_rl.evaluation``."""


COLUMNS = ("unseen_category", "unseen_instance", "train")
"""The table's columns, in the paper's order (the paper has no train column)."""


PAPER = {
    "source": "Diff-HySAC (Le et al., RA-L 2025), Table 1",
    "budget": "200 runs per cell, 200k env steps, PointNet++ on a GPU, 6D goals, simulation",
    "rows": {
        "hacman": {"unseen_category": [0.80, 0.06], "unseen_instance": [0.84, 0.05]},
        "hysac": {"unseen_category": [0.76, 0.06], "unseen_instance": [0.86, 0.05]},
        "hybrid_diff_td3": {"unseen_category": [0.78, 0.06], "unseen_instance": [0.81, 0.06]},
        "diff_hysac": {"unseen_category": [0.81, 0.05], "unseen_instance": [0.89, 0.04]},
        "hybrid_con_td3": {"unseen_category": [0.75, 0.06], "unseen_instance": [0.76, 0.06]},
        "con_hysac": {"unseen_category": [0.86, 0.05], "unseen_instance": [0.93, 0.04]},
    },
}
"""The paper's Table 1 (success, +- its interval; docs/reference.md): unseen category and unseen
instance only."""


REFERENCES = ("scripted_pusher", "oracle_planner")


REFERENCE_NAMES = {"scripted_pusher": "scripted planar pusher",
                   "oracle_planner": "oracle search planner (privileged, upper reference)"}  # fmt: skip


@dataclass(frozen=True)
class Budget:
    """A named training and evaluation budget (``--budget``)."""

    preset: str
    """the agents' --preset"""
    text: str
    """what it is, printed beside every figure"""
    label: str
    """the same in a few words (the plot's title)"""
    checkpoint_every: int
    """env steps between checkpoints"""
    flags: tuple[str, ...] = ()
    """agent flags of the budget (before those after --)"""
    run_eval_episodes: int | None = None
    """the runs' own --eval-episodes per split (None: learning.eval_episodes, 32 on PoseAlign6D-v0)"""
    episodes: int = 200
    """protocol episodes per split"""
    num_points: int = 200
    """the references' env points (the agents' own, from their preset)"""
    camera_resolution: int = 128
    planner: dict = field(default_factory=dict)
    """OracleSearchPolicy arguments beyond its defaults"""
    planner_episodes: int | None = None
    """the planner's episodes per split (None: all)"""
    ledger_in_runs: bool = False
    """write the ledger under --runs-dir unless --ledger-dir is given (a test budget)"""


BUDGETS = {
    "cpu": Budget("cpu", "--preset cpu: tiny PointNet, 200 + 200 points, 0.5 updates per env step, 50k env steps, "
                  "PoseAlign6D-v0 (train split, 6D goals), on a CPU", "--preset cpu, 50k env steps", 2_500),
    "paper": Budget("paper", "--preset paper: PointNet++, 400 + 400 points, 2 updates per env step, 200k env steps, "
                    "PoseAlign6D-v0 (train split, 6D goals)", "--preset paper, 200k env steps", 10_000,
                    num_points=400),
    "smoke": Budget("cpu", "smoke test of the machinery: 160 env steps, tiny PointNet, 32 + 32 points, 2 episodes "
                    "per split (no figure of it means anything)", "smoke test, 160 env steps", 80,
                    flags=("--total-timesteps", "160", "--num-points", "32", "--camera-resolution", "64",
                           "--learning-starts", "60", "--batch-size", "16", "--utd", "0.25", "--eval-every", "0",
                           "--buffer-size", "1000"),
                    run_eval_episodes=1, episodes=2, num_points=32, camera_resolution=64,
                    planner={"k": 4, "k_max": 4}, planner_episodes=1, ledger_in_runs=True),
}  # fmt: skip


PROTOCOL_RULE = ("episode i of a split: object k = i mod (objects), repeat r = i div (objects), reset seed "
                 "SeedSequence([split index (train 0, unseen_instance 1, unseen_category 2), k, r]).generate_state(1)[0]")  # fmt: skip


def object_set_of(extra: list[str] = ()) -> str:
    """The object set of the runs: ``PoseAlign6D-v0``'s, or one an ``--object-set`` among the agents'
    flags names."""
    from nonprehensile_gym.registration import ENV_IDS

    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--object-set", default=ENV_IDS[ENV_ID].get("object_set", "procedural44"))
    return parser.parse_known_args(list(extra))[0].object_set


def protocol_episodes(names: dict[str, list[str]], episodes: int) -> dict[str, list[list]]:
    """{split: [[object, reset seed], ...]}, ``episodes`` per split: episode i is object k = i mod
    len(names[split]), repeat r = i div len(names[split]), seed SeedSequence([split index, k, r]).

    names: {split: the split's object names in the set's order}; a split without objects is left out."""
    if episodes < 1:
        raise ValueError(f"episodes: need at least 1 per split, got {episodes}")
    out = {}
    for split in SPLITS:
        objects = list(names.get(split) or [])
        if not objects:
            continue
        rows = []
        for i in range(episodes):
            k, r = i % len(objects), i // len(objects)
            seed = int(np.random.SeedSequence([SPLITS.index(split), k, r]).generate_state(1)[0])
            rows.append([objects[k], seed])
        out[split] = rows
    return out


def digest(episodes: dict) -> str:
    """sha256 (12 hex digits) of a protocol's episodes: a row evaluated on another protocol is not reused."""
    return hashlib.sha256(json.dumps(episodes, sort_keys=True).encode()).hexdigest()[:12]


def file_digest(path: Path) -> str:
    """sha256 (12 hex digits) of a file (a model: a rerun reuses an evaluation of the same weights only)."""
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:12]
