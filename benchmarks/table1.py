"""The paper's Table 1, end to end: train, evaluate on one fixed protocol, tabulate beside the paper.

    # the CPU budget, two agents, one seed (run it again after a kill: finished runs are skipped,
    # killed ones resume from their checkpoint, cached evaluations are not redone)
    python benchmarks/table1.py --budget cpu --agents hacman hysac --seeds 1
    # what it would run, launching nothing and writing nothing
    python benchmarks/table1.py --budget cpu --agents hacman hysac --seeds 1 --dry-run
    # the paper's setting on a GPU machine, as Ray tasks with one GPU each
    python benchmarks/table1.py --budget paper --seeds 1 2 3 --launcher ray --gpus-per-run 1
    # a cheaper planner row: its first 20 episodes per split (cached in the ledger, so a later
    # run with more only adds the missing ones)
    python benchmarks/table1.py --budget cpu --planner-episodes 20
    # evaluate the finished models and the pusher again (not the runs) and say whether every
    # episode repeats the ledger's, e.g. on another machine
    python benchmarks/table1.py --budget cpu --agents hacman --seeds 1 --no-train --reevaluate learned scripted_pusher

The protocol, step by step:

1. Training. Every (agent, seed) learns ``PoseAlign6D-v0`` (the 32 train objects of procedural44,
   6D goals) as ``benchmarks/learning.py`` runs it, through the same jobs (``learning.TrainJob``):
   ``python agents/<agent>.py --preset P --seed S --env-id PoseAlign6D-v0 --checkpoint-every C
   --save-model --eval-episodes 32 <flags after -->``, into ``--runs-dir``
   (``runs/PoseAlign6D-v0__<agent>__<seed>__<time>``, the newest folder of the seed). A run whose
   final model exists is skipped, a killed one resumes from its checkpoint, one alive in another
   process is left to it. A run that the ledger holds finished and evaluated, whose folder is not
   in ``--runs-dir`` (another machine's), is not trained again: remove its ledger record to train
   it anew. ``--budget cpu`` is exactly ``learning.py --env-id PoseAlign6D-v0
   --checkpoint-every 2500`` (preset cpu), so either command continues the other's runs.
2. The episodes. One protocol for every row: ``--episodes`` (200) per split of unseen_category,
   unseen_instance and train; episode i of a split is its object k = i mod (objects in the split)
   (the split's objects in turn), repeat r = i div (objects), reset seed
   ``np.random.SeedSequence([split index, k, r]).generate_state(1)[0]`` (split index in
   train, unseen_instance, unseen_category: 0, 1, 2), reset as ``env.reset(seed=seed,
   options={"object": name})`` of ``PoseAlign6D-v0`` with that split. A shorter protocol is a
   prefix of a longer one. It is written once to ``<runs-dir>/table1_<budget>/protocol_<n>.json``.
3. Evaluation. Each final model, deterministic, by the agent itself: ``python agents/<agent>.py
   --load-model M --eval-only --eval-protocol P --eval-out O`` (through the launcher, in a
   scratch folder); every episode's success, final distance, final tilt to the goal's up direction
   and ``physics_error`` (the env's message when a diverged simulation ended it, else "") go to the
   ledger.
4. References on the same episodes, in this process (or ``--jobs`` worker processes): the scripted
   planar pusher (``nonprehensile_gym.policies.planar_push_policy``, its tie-breaking generator
   from the episode seed's policy branch, ``nonprehensile_rl.evaluation.policy_streams``, never the
   env's stream) and the privileged oracle search planner (``OracleSearchPolicy``, seeded from the
   same branch; it simulates candidate pokes on the true state: an upper reference, not a
   baseline). The planner's default search costs a few
   seconds for an episode it solves in a few pokes and up to about a minute for one it does not
   (up to 1,920 simulated pokes at 10-25 ms on one core), hours for 600 episodes:
   ``--planner-episodes N`` runs the first N of each split (a balanced prefix: every object in
   turn), and its episodes are cached in the ledger, so a rerun (with more) does not redo them.
   A cached row (a reference's episodes, a learned model's evaluation) is reused only under the
   package version, code digest and policy-stream rule that made it (``reference_code``,
   ``evaluation_code``); otherwise it is run again, or, for a model that is gone, kept labelled
   with its package version and left out of the comparisons.
5. The ledger ``<ledger-dir>/table1_<budget>.json`` (``docs/results/`` by default; the smoke budget
   writes under ``--runs-dir`` unless given): per row and split every episode's object, seed,
   success, final distance (m) and final tilt to the goal's up direction (deg), with the pokes,
   invalid pokes and ``physics_error``; per protocol episode its category and whether its goal needs
   a face change (the start's up direction more than 45 deg from the goal's in the object frame,
   ``benchmarks/solvability.py``'s definition); the learning curves' series; and the summary
   that is printed and shown on the results page (``scripts/results_page.py``).
6. The report: success per split with Wilson 95 % intervals in the paper's layout (methods by
   unseen category, unseen instance, train), seeds pooled under one precision, checkpoint rule
   and package version, and with bootstrap intervals over objects (and seeds); paired
   comparisons of the rows on their shared episodes (difference with Newcombe's interval, exact
   McNemar, Holm over the table's comparisons, ``benchmarks/intervals.py``); the paper's numbers beside ours,
   labelled with the paper's budget (200 runs, 200k env steps, PointNet++ on a GPU); success on
   goals that need a face change vs the same face; success per category; the failures (final
   distance of the failed episodes, near misses within twice the success distance, those that
   ended on the goal's face, the share of invalid pokes and the episodes a diverged simulation
   ended, where recorded); and the learning
   curves (success vs env steps, mean and spread over seeds, ``scripts/plot_curves.py``) to ``--plot``.

A run or an evaluation that failed (with Ray: after its retries) is left out of the table, named,
and makes the command exit with status 1 after the ledger of the others is written; running the
command again continues it. Several commands may run at once (e.g. one per agent): each merges its
rows into the ledger as it is when it writes (under a lock), so none loses another's.

Budgets (``--budget``): ``cpu``: ``--preset cpu`` (tiny PointNet, 200 + 200 points, 0.5 updates
per env step, 50k env steps, checkpoints every 2500); ``paper``: ``--preset paper`` (PointNet++,
400 + 400 points, 2 updates per env step, 200k env steps: a GPU); ``smoke``: a test of the
machinery (160 env steps, 32 points, the tiny net, 2 episodes per split).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from benchmarks import launchers, learning
from benchmarks.common import AGENT_NAMES, HYBRID_AGENTS, ROOT, read_ledger, run_key, write_ledger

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


# --- the protocol ---------------------------------------------------------------------------------------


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


# --- the evaluation of a final model (a launcher job) ---------------------------------------------------


@dataclass(frozen=True)
class EvalJob:
    """``python agents/<agent>.py --load-model M --eval-only --eval-protocol P --eval-out O``, in a
    scratch folder (the evaluation's TensorBoard folder would otherwise be the newest of its seed)."""

    agent: str
    seed: int
    model: Path
    protocol: Path
    out: Path
    log: Path
    python: str = sys.executable
    cwd: Path | None = None
    mode: str = "deterministic"  # the agents' --eval-mode

    @property
    def name(self) -> str:
        return f"evaluation {self.agent} seed {self.seed}" + ("" if self.mode == "deterministic" else f" ({self.mode})")

    def command(self) -> list[str]:
        return [self.python, str(ROOT / "agents" / f"{self.agent}.py"), "--load-model", str(self.model),
                "--eval-only", "--eval-protocol", str(self.protocol), "--eval-out", str(self.out),
                "--eval-mode", self.mode]  # fmt: skip

    def skip_note(self) -> str:
        return f"{self.name}: nothing to do"


# --- the references: pusher and planner, one episode each ----------------------------------------------

_ENVS: dict = {}


def reference_code() -> dict:
    """What made a reference row's episodes besides its configuration, part of its cache key: the
    package version (the physics), the digest of nonprehensile_gym's code (env, task, physics, the
    pusher and the planner: ``code_digest``) and the rule of the policy's generator."""
    from benchmarks.common import code_digest, package_version
    from nonprehensile_rl.evaluation import POLICY_STREAMS

    return {"package_version": package_version(), "code_sha256": code_digest("nonprehensile_gym"),
            "policy_streams": POLICY_STREAMS}  # fmt: skip


def reference_episode(job: tuple) -> dict:
    """One protocol episode of a reference policy (a worker's envs are cached between calls).

    job: (kind "scripted_pusher" | "oracle_planner", env_id, object_set, split, object, seed, num_points,
    camera_resolution, planner kwargs). Returns {"split", "object", "seed", "category", "success",
    "distance" (m), "pokes", "invalid_pokes", "start_tilt_deg", "needs_face_change", "face_changed",
    "final_tilt_deg" (the final up direction's angle to the goal's, object frame),
    "simulated_pokes", "physics_error", "wall_s"}."""
    import gymnasium as gym

    import nonprehensile_gym  # noqa: F401  (registers the ids)
    from nonprehensile_gym.geometry import GOAL_FACE_CHANGE_ANGLE, final_tilt_deg, tilt_angle
    from nonprehensile_gym.policies import OracleSearchPolicy, planar_push_policy
    from nonprehensile_rl.evaluation import policy_streams

    kind, env_id, object_set, split, name, seed, num_points, camera_resolution, planner = job
    key = (kind, env_id, object_set, split, num_points, camera_resolution)
    if key not in _ENVS:  # the pusher reads the contact normals
        _ENVS[key] = gym.make(env_id, split=split, object_set=object_set, num_points=num_points,
                              camera_resolution=camera_resolution, include_normals=kind == "scripted_pusher")
    env = _ENVS[key]
    start = time.perf_counter()
    obs, info = env.reset(seed=seed, options={"object": name})
    start_quat, goal_quat = info["object_pose"][3:], info["goal_pose"][3:]
    policy_seq = policy_streams(seed)[0]  # the episode's policy branch, not the env's stream
    if kind == "scripted_pusher":
        rng = np.random.default_rng(policy_seq)
        policy, search = (lambda o: planar_push_policy(o, rng)), None
    else:
        search = OracleSearchPolicy(seed=policy_seq, **planner)
        policy = lambda o: search(env, o)
    pokes = invalid = simulated = 0
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy(obs))
        pokes += 1
        invalid += not info["poke_valid"]
        simulated += search.last_search.simulated_pokes if search is not None else 0
        done = terminated or truncated
    tilt = tilt_angle(start_quat, goal_quat)
    return {"split": split, "object": name, "seed": seed, "category": info["category"],
            "success": float(info["is_success"]), "distance": round(float(info["distance"]), 5), "pokes": pokes,
            "invalid_pokes": invalid, "start_tilt_deg": round(float(np.degrees(tilt)), 2),
            "needs_face_change": bool(tilt > GOAL_FACE_CHANGE_ANGLE),
            "face_changed": bool(tilt_angle(start_quat, info["object_pose"][3:]) > GOAL_FACE_CHANGE_ANGLE),
            "final_tilt_deg": round(final_tilt_deg(info["object_pose"], info["goal_pose"]), 2),
            "simulated_pokes": simulated, "physics_error": str(info.get("physics_error", "")),
            "wall_s": round(time.perf_counter() - start, 2)}  # fmt: skip


EPISODE_FIELDS = ("success", "distance", "pokes", "invalid_pokes", "face_changed", "final_tilt_deg",
                  "simulated_pokes", "physics_error", "wall_s")  # fmt: skip
"""Per-episode lists of a reference row's split (beside "objects" and "seeds"); a field that an older
ledger's episode lacks is None there ("physics_error": "" for none, the env's message for a
diverged simulation)."""


def reference_split(records: list[dict]) -> dict:
    """A row's split from episode records, in their order: {"objects", "seeds", field: [...]}."""
    out = {"objects": [r["object"] for r in records], "seeds": [r["seed"] for r in records]}
    out.update({f: [r.get(f) for r in records] for f in EPISODE_FIELDS})
    return out


def stale_note(row: dict | None, config: dict) -> str:
    """Why a ledger's reference row is not reused under ``config`` ("" where it is, or there is none):
    the fields of its configuration that differ, the package version and the code's digest among them."""
    if not row or row.get("config") == config:
        return ""
    old = row.get("config") or {}
    differ = [f"{k} {'(not recorded)' if old.get(k) is None else old[k]} -> {config[k]}" for k in config
              if old.get(k) != config[k]]  # fmt: skip
    return "the ledger's were made under another " + "; ".join(differ) + ": not reused"


def cached_episodes(row: dict | None, config: dict) -> dict[tuple, dict]:
    """{(split, object, seed): episode record} of a ledger's reference row made with ``config``: the
    same configuration, package version, code digest and policy-stream rule (``reference_code``)."""
    if not row or row.get("config") != config:
        return {}
    out = {}
    for split, s in row["splits"].items():
        for i, (name, seed) in enumerate(zip(s["objects"], s["seeds"])):
            out[(split, name, seed)] = {"split": split, "object": name, "seed": seed,
                                        **{f: s[f][i] for f in EPISODE_FIELDS if f in s}}  # fmt: skip
    return out


def run_references(jobs: list[tuple], workers: int) -> list[dict]:
    """reference_episode of every job, in order, in ``workers`` processes (1: this one); progress on
    stderr."""
    import multiprocessing

    done = []
    with contextlib.ExitStack() as stack:
        if workers > 1 and len(jobs) > 1:
            pool = stack.enter_context(multiprocessing.get_context("spawn").Pool(min(workers, len(jobs))))
            results = pool.imap(reference_episode, jobs)
        else:
            results = map(reference_episode, jobs)
        for r in results:
            done.append(r)
            print(f"[{jobs[0][0]} {len(done)}/{len(jobs)}] {r['split']} {r['object']} seed {r['seed']}: "
                  f"success {r['success']:.0f}, {100 * r['distance']:.1f} cm, {r['wall_s']:.1f} s",
                  file=sys.stderr, flush=True)  # fmt: skip
    return done


# --- the summary: what the tables show -------------------------------------------------------------------


def _rate(success: list[float]) -> dict:
    from benchmarks.final_eval import wilson_interval

    k, n = round(sum(success)), len(success)
    lo, hi = wilson_interval(k, n)
    return {"k": k, "n": n, "rate": round(k / n, 4), "lo": round(lo, 4), "hi": round(hi, 4)}


def summarise_row(label: str, method: str, kind: str, splits: list[dict], episodes: dict, seeds: list) -> dict:
    """The summary of one table row from its seeds' splits ({split: {"objects", "seeds", "success",
    "distance", ...}} each; episodes: the ledger's protocol table, {split: [[object, seed, category,
    needs face change, start tilt], ...]}). Success with its Wilson 95 % interval per split, on
    face-change goals and same-face goals, per category; the failed episodes' final distance
    (cm: quartiles), near misses (< twice the success distance), those left on the goal's face
    (final up direction within ``GOAL_FACE_CHANGE_ANGLE`` of the goal's: a miss in place or yaw, not
    in face), invalid pokes and diverged simulations (where recorded; a diverged episode's distance,
    read from the broken state, is left out of the distances, the split's mean final distance
    included)."""
    from nonprehensile_gym.geometry import GOAL_FACE_CHANGE_ANGLE
    from nonprehensile_gym.reward import SUCCESS_DISTANCE

    row = {"label": label, "method": method, "kind": kind, "seeds": seeds, "splits": {}, "face": {},
           "categories": {}}  # fmt: skip
    failures, invalid, pokes, diverged = [], 0, 0, 0
    near = need = on_face = face_known = 0
    for split in COLUMNS:
        parts = [s[split] for s in splits if split in s]
        if not parts:
            continue
        info = {(name, seed): (cat, face) for name, seed, cat, face, _ in episodes[split]}
        success = [x for p in parts for x in p["success"]]
        distance = [x for p in parts for x in p["distance"]]
        keys = [(name, seed) for p in parts for name, seed in zip(p["objects"], p["seeds"])]
        errors = [e for p in parts for e in p.get("physics_error") or [None] * len(p["success"])]
        kept = [d for d, error in zip(distance, errors) if not error]  # a diverged state's distance is no distance
        row["splits"][split] = {**_rate(success), "distance_cm": round(100 * float(np.mean(kept)), 2) if kept else None,
                                "diverged": sum(bool(e) for e in errors)}  # fmt: skip
        change = [ok for ok, key in zip(success, keys) if info[key][1]]
        same = [ok for ok, key in zip(success, keys) if not info[key][1]]
        row["face"][split] = {"change": [round(sum(change)), len(change)], "same": [round(sum(same)), len(same)]}
        cats: dict[str, list] = {}
        for ok, key in zip(success, keys):
            cats.setdefault(info[key][0], []).append(ok)
        row["categories"][split] = {c: [round(sum(v)), len(v)] for c, v in sorted(cats.items())}
        tilts = [t for p in parts for t in p.get("final_tilt_deg") or [None] * len(p["success"])]
        for ok, d, key, error, tilt in zip(success, distance, keys, errors, tilts):
            if error:
                diverged += 1
            elif not ok:
                failures.append(d)
                near += d < 2 * SUCCESS_DISTANCE
                on_face += tilt is not None and tilt <= np.degrees(GOAL_FACE_CHANGE_ANGLE)
                face_known += tilt is not None
            need += not ok and info[key][1]
        if all("invalid_pokes" in p for p in parts):
            invalid += sum(x for p in parts for x in p["invalid_pokes"])
            pokes += sum(x for p in parts for x in p["pokes"])
    recorded = all("invalid_pokes" in s[split] for s in splits for split in s)
    errors_recorded = all(e is not None for s in splits for split in s for e in s[split].get("physics_error") or [None])
    q = np.percentile(failures, [25, 50, 75]) if failures else [None] * 3
    row["failures"] = {"n": len(failures) + diverged, "p25_cm": _cm(q[0]), "median_cm": _cm(q[1]),
                       "p75_cm": _cm(q[2]), "near_miss": int(near), "needs_face_change": int(need),
                       "invalid_poke_share": round(invalid / pokes, 4) if recorded and pokes else None,
                       "diverged": diverged if errors_recorded else None,
                       "on_goal_face": int(on_face) if face_known else None,
                       "on_goal_face_of": int(face_known) if 0 < face_known < len(failures) else None}  # fmt: skip
    return row


def _cm(x):
    return None if x is None else round(100 * float(x), 2)


BOOTSTRAP = {"replicates": 10_000, "seed": 0, "confidence": 0.95}
"""The object-level bootstrap (``benchmarks.intervals.object_bootstrap``): split i's draws come from
``SeedSequence([seed, i])``, the same objects drawn for every row of the split."""

EVALUATION_FIELDS = ("package_version", "code_sha256", "policy_streams")
"""What made an evaluation besides its model and protocol: the package version (the physics), the
code's digest and the rule of the policy's generator; part of every cache key."""


def evaluation_of(made: dict | None) -> dict:
    """{field: value or None} of ``EVALUATION_FIELDS`` in a learned record's ``evaluation_code`` or a
    reference row's ``config``."""
    return {f: (made or {}).get(f) for f in EVALUATION_FIELDS}


def summarise(book: dict) -> dict:
    """{"rows": [...], "paired": [...], "statistics": {...}, "other_protocol": [...]}. rows: the learned
    rows pooled over the seeds of one (agent, precision, checkpoint rule, package version), in the
    paper's order, then the references, each as ``summarise_row`` with per split its object-level
    bootstrap interval (``object_lo``, ``object_hi``) and what evaluated it (``evaluation``); rows
    evaluated on another protocol than the ledger's (another --episodes) are named, not pooled.
    paired: ``paired_comparisons``."""
    from benchmarks.intervals import object_bootstrap

    rows, units = [], []
    sha = book["protocol"]["sha256"]
    learned = [r for r in book["runs"] if r.get("splits") and r.get("protocol_sha256") == sha]
    other = [f"{r['agent']} seed {r['seed']} ({r['precision']})" for r in book["runs"]
             if r.get("splits") and r.get("protocol_sha256") != sha]  # fmt: skip
    groups: dict[tuple, list] = {}
    for r in learned:  # seeds pool only under the same precision, checkpoint rule and package version
        made = evaluation_of(r.get("evaluation_code"))
        groups.setdefault((r["agent"], r["precision"], r.get("checkpoint_rule"), made["package_version"]), []).append(r)
    kinds: dict[str, list] = {}
    for key in groups:
        kinds.setdefault(key[0], []).append(key)
    rank = {a: i for i, a in enumerate(HYBRID_AGENTS)}

    def bootstrap(row: dict, per_seed: list[dict]) -> None:
        for split in row["splits"]:
            parts = [p[split] for p in per_seed if split in p]
            objects = parts[0]["objects"]
            index = {(n, sd): i for i, (n, sd) in enumerate(zip(objects, parts[0]["seeds"]))}
            wins = np.zeros((len(parts), len(objects)))
            for j, p in enumerate(parts):
                for name, seed, ok in zip(p["objects"], p["seeds"], p["success"]):
                    wins[j, index[(name, seed)]] = ok
            rng = np.random.default_rng(np.random.SeedSequence([BOOTSTRAP["seed"], SPLITS.index(split)]))
            lo, hi = object_bootstrap(wins, objects, rng, BOOTSTRAP["replicates"], BOOTSTRAP["confidence"])
            row["splits"][split].update(object_lo=round(lo, 4), object_hi=round(hi, 4), objects=len(set(objects)))

    for key, group in sorted(groups.items(), key=lambda kv: (rank.get(kv[0][0], 99), [str(x) for x in kv[0]])):
        agent, precision, rule, version = key
        group = sorted(group, key=lambda r: r["seed"])
        keys = kinds[agent]  # the agent's rows: each says what sets it apart from the others
        texts = (precision, f"{rule} checkpoints", f"package {version}")
        label = AGENT_NAMES.get(agent, agent) + "".join(
            f" ({text})" for i, text in enumerate(texts) if len({k[i + 1] for k in keys}) > 1)
        seeds = [r["seed"] for r in group]
        row = summarise_row(label, agent, "learned", [r["splits"] for r in group], book["episodes"], seeds)
        made = [evaluation_of(r.get("evaluation_code")) for r in group]
        row.update(precision=precision, checkpoint_rule=rule,
                   env_steps=sorted({r.get("env_steps") for r in group}, key=str),
                   paper=book["paper"]["rows"].get(agent),
                   evaluation=made[0] if len({str(m) for m in made}) == 1 else made,
                   per_seed={str(r["seed"]): {c: _rate(r["splits"][c]["success"]) for c in COLUMNS if c in r["splits"]}
                             for r in group})  # fmt: skip
        bootstrap(row, [r["splits"] for r in group])
        if all(r.get("splits_stochastic") for r in group):
            row["stochastic"] = {c: _rate([x for r in group for x in r["splits_stochastic"][c]["success"]])
                                 for c in COLUMNS if all(c in r["splits_stochastic"] for r in group)}  # fmt: skip
        rows.append(row)
        for r in group:  # the paired tests compare single evaluations: one model on the protocol's episodes
            units.append({"label": label if len(group) == 1 else f"{label} seed {r['seed']}", "method": agent,
                          "package_version": version, "splits": r["splits"]})  # fmt: skip
    for kind in REFERENCES:
        ref = book.get("references", {}).get(kind)
        if ref and ref.get("splits"):
            row = summarise_row(REFERENCE_NAMES[kind], kind, kind, [ref["splits"]], book["episodes"], [])
            row["episodes_per_split"] = {s: len(v["success"]) for s, v in ref["splits"].items()}
            row["evaluation"] = evaluation_of(ref.get("config"))
            bootstrap(row, [ref["splits"]])
            rows.append(row)
            if kind == "scripted_pusher":
                units.append({"label": row["label"], "method": kind, "splits": ref["splits"],
                              "package_version": row["evaluation"]["package_version"]})  # fmt: skip
    paired, left_out = paired_comparisons(units, book.get("package_version"))
    statistics = {"bootstrap": BOOTSTRAP, "comparisons": len(paired), "multiplicity": "holm",
                  "left_out_of_comparisons": left_out}  # fmt: skip
    return {"rows": rows, "paired": paired, "statistics": statistics, "other_protocol": other}


def _sig(p: float) -> float:
    return float(f"{p:.3g}")


def paired_comparisons(units: list[dict], version: str | None) -> tuple[list[dict], list[str]]:
    """The paired tests of a table: per split (in ``COLUMNS`` order), each learned evaluation against
    the scripted pusher, then each pair of learned evaluations, on the episodes both ran (matched by
    object and seed): ``benchmarks.intervals.paired_comparison`` of the first against the second, with
    its Holm-adjusted p-value over all the comparisons returned (``p_holm``). units: [{"label",
    "method", "package_version", "splits"}], single evaluations; only those of the table's package
    ``version`` are compared (another version is another simulation of the episodes), the others are
    returned by label."""
    from benchmarks.intervals import holm, paired_comparison

    same = [u for u in units if u["package_version"] == version]
    left_out = [u["label"] for u in units if u["package_version"] != version]
    learned = [u for u in same if u["method"] not in REFERENCES]
    pusher = [u for u in same if u["method"] == "scripted_pusher"]
    pairs = [(u, p) for u in learned for p in pusher]
    pairs += [(learned[i], learned[j]) for i in range(len(learned)) for j in range(i + 1, len(learned))]
    out = []
    for split in COLUMNS:
        for first, second in pairs:
            if split not in first["splits"] or split not in second["splits"]:
                continue
            a, b = ({(name, seed): ok for name, seed, ok in zip(s["objects"], s["seeds"], s["success"])}
                    for s in (first["splits"][split], second["splits"][split]))  # fmt: skip
            keys = [k for k in a if k in b]
            if not keys:
                continue
            test = paired_comparison([a[k] for k in keys], [b[k] for k in keys])
            test = {k: round(v, 4) if isinstance(v, float) else v for k, v in test.items()} | {"p": _sig(test["p"])}
            out.append({"split": split, "first": first["label"], "second": second["label"], **test})
    for test, adjusted in zip(out, holm([t["p"] for t in out])):
        test["p_holm"] = _sig(adjusted)
    return out, left_out


# --- the report: markdown from a ledger (printed here, and on the results page) ------------------------


def _cell(s: dict | None) -> str:
    return "-" if s is None else f"{s['rate']:.2f} [{s['lo']:.2f}, {s['hi']:.2f}] ({s['k']}/{s['n']})"


def _frac(kn) -> str:
    k, n = kn
    return "-" if not n else f"{k / n:.2f} ({k}/{n})"


def _table(header: list[str], rows: list[list]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + [
        "| " + " | ".join("-" if v is None else str(v) for v in row) + " |" for row in rows]  # fmt: skip


def _seeds(row: dict) -> str:
    if row["kind"] != "learned":
        per = row.get("episodes_per_split", {})
        return "-" if len(set(per.values())) != 1 else f"({next(iter(per.values()))} ep./split)"
    return ", ".join(map(str, row["seeds"]))


def markdown(book: dict, level: str = "###") -> list[str]:
    """The report of a Table 1 ledger: the table in the paper's layout beside the paper's numbers, the
    budget statement, face change vs same face, per category, the failures. Every number is the
    ledger's ``summary``."""
    from nonprehensile_gym.geometry import GOAL_FACE_CHANGE_ANGLE
    from nonprehensile_gym.reward import SUCCESS_DISTANCE

    face_deg, success_cm = f"{np.degrees(GOAL_FACE_CHANGE_ANGLE):.0f} deg", f"{100 * SUCCESS_DISTANCE:.0f} cm"
    rows = book["summary"]["rows"]
    columns = [c for c in COLUMNS if any(c in r["splits"] for r in rows)]
    head = [c.replace("_", " ") for c in columns]
    out = [f"{level} Table 1 protocol, budget `{book['budget']}`: `{book['env_id']}`", "",
           f"Budget: {book['budget_text']}. Protocol: {book['protocol']['episodes_per_split']} episodes per split, "
           f"the same for every row (sha256 `{book['protocol']['sha256']}`: {book['protocol']['rule']}). "
           "Deterministic success with its Wilson 95 % interval over the row's episodes (successes/episodes); "
           "a row pools the seeds of one precision, checkpoint rule and package version (`package`: the package "
           f"version that evaluated it; this ledger was written by {book.get('package_version') or '(not recorded)'}). "
           f"Command: `{book['command']}`.", ""]  # fmt: skip
    body = []
    for r in rows:
        paper = r.get("paper") or {}
        body.append([r["label"], _seeds(r)] + [_cell(r["splits"].get(c)) for c in columns]
                    + [f"{paper[c][0]:.2f} +- {paper[c][1]:.2f}" if c in paper else None
                       for c in ("unseen_category", "unseen_instance")] + [_package(r, book)])  # fmt: skip
    out += _table(["method", "seeds"] + head + ["paper: unseen category", "paper: unseen instance", "package"], body)
    out += [""]
    rules = [r for r in rows if r.get("checkpoint_rule") == "reset"]
    if rules:
        out += [", ".join(r["label"] for r in rules) + ": trained under the older checkpoint rule ('reset': a "
                "checkpoint cut the running episodes, so the checkpoint interval is part of its numbers; the others "
                "'snapshot': the episodes were saved and continued). Seeds of the two rules are not pooled.", ""]
    out += _object_section(rows, columns, head, book["summary"].get("statistics", {}))
    out += _paired_section(book["summary"], level)
    stochastic = [r for r in rows if r.get("stochastic")]
    if stochastic:
        from nonprehensile_rl.evaluation import COUPLED_STREAMS

        coupled = [r["label"] for r in stochastic if _streams(r) == COUPLED_STREAMS]
        out += ["The same models' stochastic policy (`--eval-mode stochastic`: sampled location and motion, as "
                "they explore; HACMan's rule softmax(Q1 / T) with epsilon), on the same episodes:", ""]  # fmt: skip
        out += _table(["method", "seeds"] + head + ["policy streams"],
                      [[r["label"], _seeds(r)] + [_cell(r["stochastic"].get(c)) for c in columns]
                       + ["coupled" if r["label"] in coupled else _streams(r) and "independent" or "not recorded"]
                       for r in stochastic]) + [""]  # fmt: skip
        if coupled:
            out += [f"{', '.join(coupled)}: evaluated under the coupled streams ({COUPLED_STREAMS}), before each "
                    "policy got its own branch of the episode seed; their models are gone, so they stand as "
                    "evaluated. HACMan's epsilon draw there replayed the env's scale draw (every first-poke "
                    "exploration fell on a 0.8-scale episode); the SAC agents sample from torch's generator, which "
                    "the coupling did not touch, but their torch seed was the episode seed itself. The "
                    "deterministic rows draw nothing.", ""]  # fmt: skip
    if book["summary"].get("other_protocol"):
        out += ["Evaluated on another protocol, not in the table (run the command again with their seeds): "
                + ", ".join(book["summary"]["other_protocol"]) + ".", ""]  # fmt: skip
    several = [r for r in rows if len(r.get("per_seed", {})) > 1]
    if several:
        out += ["Per seed:", ""]
        body = [[r["label"], seed] + [_cell(cells.get(c)) for c in columns]
                for r in several for seed, cells in r["per_seed"].items()]  # fmt: skip
        out += _table(["method", "seed"] + head, body) + [""]
    planner = book.get("references", {}).get("oracle_planner")
    out += [f"The paper's columns are the paper's figures ({book['paper']['source']}): {book['paper']['budget']}; "
            f"ours are at the budget `{book['budget']}` ({book['budget_text']}), so the two are not the same "
            "experiment. The scripted pusher and the planner ran on the same episodes"
            + (f"; the planner on the first {', '.join(f'{n} {s}' for s, n in planner['episodes_run'].items())} "
               "episodes of the splits (every object in turn), with the simulator as its model"
               if planner else "") + ".", ""]  # fmt: skip
    out += [f"{level}# Goals that need a face change vs the same face", "",
            f"A goal needs a face change when the start's up direction is more than {face_deg} from the goal's in the "
            "object frame (`benchmarks/solvability.py`); success (successes/episodes):", ""]  # fmt: skip
    body = [[r["label"]] + [_frac(r["face"][c][k]) if c in r["face"] else None for c in columns
                            for k in ("change", "same")] for r in rows]  # fmt: skip
    out += _table(["method"] + [f"{h}: {k}" for h in head for k in ("face change", "same face")], body) + [""]
    out += [f"{level}# Success per category", "", "Seeds pooled: success (successes/episodes).", ""]
    cats = [(c, cat) for c in columns for cat in sorted({k for r in rows for k in r["categories"].get(c, {})})]
    body = [[cat, c.replace("_", " ")] + [_frac(r["categories"].get(c, {}).get(cat, [0, 0])) for r in rows]
            for c, cat in cats]  # fmt: skip
    out += _table(["category", "split"] + [r["label"] for r in rows], body) + [""]
    out += [f"{level}# How the final models fail", "",
            "Over the failed episodes of all splits: the final distance (cm: median [quartiles]), near misses "
            f"(final distance under twice the {success_cm} success distance), failures on goals that need a face change, "
            f"failures that ended on the goal's face (the final up direction within {face_deg} of the goal's: a miss in "
            "place or yaw, not in face), "
            "the share of all the row's pokes that were invalid (the pre-contact pose in collision or out of "
            "reach: the env ran no motion), and the episodes that a diverged simulation ended (the env's "
            "`physics_error`: a failure of the physics, not of the policy; left out of the distances). 'not "
            "recorded' where the row's records lack the count; 'k of m': of the m failures whose seeds' records "
            "hold their final face.", ""]  # fmt: skip
    body = []
    for r in rows:
        f = r["failures"]
        dist = "-" if f["median_cm"] is None else f"{f['median_cm']:.1f} [{f['p25_cm']:.1f}, {f['p75_cm']:.1f}]"
        share = "not recorded" if f["invalid_poke_share"] is None else f"{f['invalid_poke_share']:.2f}"
        diverged = "not recorded" if f.get("diverged") is None else f["diverged"]
        on_face = "not recorded" if f.get("on_goal_face") is None else f["on_goal_face"]
        if f.get("on_goal_face_of") is not None:  # a seed's older records lack the final face
            on_face = f"{on_face} of {f['on_goal_face_of']}"
        body.append([r["label"], f["n"], dist, f["near_miss"], f["needs_face_change"], on_face, share, diverged])
    out += _table(["method", "failures", "final distance (cm)", "near misses", "needed a face change",
                   "ended on the goal's face", "invalid pokes", "diverged"], body) + [""]  # fmt: skip
    learned = [r for r in book["runs"] if r.get("eval_success")]
    if learned:
        out += ["Learning runs: " + "; ".join(
            f"{AGENT_NAMES.get(r['agent'], r['agent'])} seed {r['seed']} ({r['precision']}): "
            f"{'finished' if r.get('finished') else 'running'} at {_steps(r.get('env_steps'))} env steps"
            + (f", {r['wall_time_s'] / 3600:.2f} h" if r.get("wall_time_s") else "")
            + f", `{r.get('machine', 'not recorded')}`" for r in learned)
            + ".", ""]  # fmt: skip
    return out


def _package(row: dict, book: dict) -> str:
    made = row.get("evaluation") or {}
    if isinstance(made, list):
        return "several"
    version = made.get("package_version") or "not recorded"
    other = made.get("package_version") != book.get("package_version")
    stale = made.get("code_sha256") and book.get("code_sha256") and row["kind"] != "learned" and (
        made["code_sha256"] != book["code_sha256"])  # fmt: skip
    return version + (" (another version: not compared)" if other else "") + (" (older code)" if stale else "")


def _streams(row: dict) -> str | None:
    made = row.get("evaluation") or {}
    return None if isinstance(made, list) else made.get("policy_streams")


def _bootstrap_cell(s: dict | None) -> str:
    if s is None or s.get("object_lo") is None:
        return "-"
    return f"{s['rate']:.2f} [{s['object_lo']:.2f}, {s['object_hi']:.2f}] ({s['objects']} objects)"


def _object_section(rows: list[dict], columns: list[str], head: list[str], statistics: dict) -> list[str]:
    boot = statistics.get("bootstrap")
    if not boot:
        return []
    out = ["Where the uncertainty is: a split's episodes come from a few objects (unseen category: 5, unseen "
           "instance: 7) and most rows from one training seed, so the Wilson interval above, which takes every "
           "episode for an independent trial, is the interval of these objects and this seed only. Below, the same "
           "success with a bootstrap interval over objects: each replicate draws the split's objects with "
           "replacement and, within each object drawn, the row's seeds with replacement (rliable's stratified "
           "bootstrap with the objects as its tasks, resampled too), "
           f"{boot['replicates']:,} replicates, percentile {100 * boot['confidence']:.0f} % interval, the same object "
           "draws for every row (seeded). It is the interval of a claim about new objects of the split; with 5 "
           "objects it is itself coarse, and a row of one seed still says nothing of another seed.", ""]  # fmt: skip
    body = [[r["label"], _seeds(r)] + [_bootstrap_cell(r["splits"].get(c)) for c in columns] for r in rows]
    return out + _table(["method", "seeds"] + [f"{h}: over objects" for h in head], body) + [""]


def _p(x: float) -> str:
    return "< 0.0001" if x < 1e-4 else f"{x:.4f}"


def _paired_section(summary: dict, level: str) -> list[str]:
    tests = summary.get("paired")
    if not tests:
        return []
    stats = summary.get("statistics", {})
    out = [f"{level}# Paired comparisons", "",
           "Every row ran the same episodes, so two rows are compared episode by episode, not by whether their "
           "intervals overlap: the difference in success (first minus second) with its 95 % score interval for "
           "paired proportions (Newcombe's method 10), the episodes only one of the two solved, and the exact "
           "McNemar test (two-sided binomial test of those discordant episodes). The family is the "
           f"{stats.get('comparisons', len(tests))} comparisons of this table (per split, each learned evaluation "
           "against the scripted pusher and each pair of learned evaluations; a row of several seeds is compared "
           "seed by seed); Holm's step-down adjustment keeps the chance of any false claim among them under 5 % "
           "whatever their dependence: a difference is claimed where the Holm p is under 0.05 (in bold). Not "
           "adjusted for the object-level uncertainty above: a paired test says the two policies differ on these "
           "episodes, of these objects.", ""]  # fmt: skip
    if stats.get("left_out_of_comparisons"):
        out += ["Left out (another package version than the table's, another simulation of the episodes): "
                + ", ".join(stats["left_out_of_comparisons"]) + ".", ""]
    body = []
    for t in tests:
        holm = _p(t["p_holm"])
        body.append([t["split"].replace("_", " "), t["first"], t["second"],
                     f"{(t['both'] + t['first_only']) / t['n']:.3f} / {(t['both'] + t['second_only']) / t['n']:.3f}",
                     f"{t['first_only']} / {t['second_only']}", f"{t['diff']:+.3f} [{t['lo']:+.3f}, {t['hi']:+.3f}]",
                     _p(t["p"]), f"**{holm}**" if t["p_holm"] < 0.05 else holm])  # fmt: skip
    return out + _table(["split", "first", "second", "success", "only first / only second", "difference [95 %]",
                         "McNemar p", "Holm p"], body) + [""]  # fmt: skip


# --- the command --------------------------------------------------------------------------------------


@contextlib.contextmanager
def ledger_lock(work: Path):
    """Holds an exclusive lock (``<work>/ledger.lock``) while one command reads, merges and writes the
    ledger, so that commands that run at once (one per agent, say) never write over each other."""
    import fcntl

    work.mkdir(parents=True, exist_ok=True)
    with open(work / "ledger.lock", "w") as f:  # closing the file releases the lock
        fcntl.flock(f, fcntl.LOCK_EX)
        yield


def merge_into(current: dict, header: dict, rows: dict, refs: dict, protocol: dict, found: dict) -> dict:
    """The ledger to write: ``header`` (budget, protocol, command, ...), the ledger's runs as they are
    now (``current``, read under the lock) with this command's ``rows`` ({(agent, seed, precision):
    record}) in their place, this command's references ``refs``, the protocol's episode table
    (``episode_table`` from the pusher's episodes run now, ``found``, or the ledger's), and the summary."""
    runs = {run_key(r): r for r in current.get("runs", [])}
    runs.update(rows)
    book = {**header, "episodes": episode_table(protocol, found, current.get("episodes", {})), "references": refs,
            "runs": sorted(runs.values(), key=lambda r: (HYBRID_AGENTS.index(r["agent"]), r["seed"], r["precision"]))}  # fmt: skip
    book["summary"] = summarise(book)
    return book


def ledger_file(folder: Path, budget: str) -> Path:
    return Path(folder) / f"table1_{budget}.json"


def training_jobs(budget: str, agents: list[str], seeds: list[int], extra: list[str] = (),
                  runs_dir: Path | None = None) -> list[learning.TrainJob]:
    """The learning runs of a budget: ``benchmarks/learning.py``'s jobs on ``PoseAlign6D-v0`` with the
    budget's preset, checkpoint interval and flags, then ``extra`` (the flags after --). ``cpu``'s are
    those of ``learning.py --env-id PoseAlign6D-v0 --checkpoint-every 2500``."""
    if budget not in BUDGETS:
        raise ValueError(f"budget: must be one of {tuple(BUDGETS)}, got {budget!r}")
    b = BUDGETS[budget]
    return learning.train_jobs(agents, seeds, ENV_ID, b.preset, b.checkpoint_every, [*b.flags, *extra],
                               b.run_eval_episodes, runs_dir)  # fmt: skip


def _steps(n) -> str:
    return "-" if n is None else f"{n / 1000:.0f}k" if n >= 1000 else str(n)


def learned_record(job, here: str) -> dict | None:
    """A run's ledger record from its folder (``learning.read_run``): precision, env steps, wall time,
    evaluation series; None without a folder or without an agent's table yet."""
    run = job.folder()
    if run is None:
        return None
    try:
        record = learning.read_run(run)
    except ValueError as err:  # killed before it wrote anything
        print(f"{run.name}: not read: {err}", flush=True)
        return None
    return {"agent": job.agent, "seed": job.seed, "finished": job.finished(), **record, "machine": here}


EVAL_MODES = {"deterministic": "splits", "stochastic": "splits_stochastic"}
"""The agents' --eval-mode and the ledger field of its results: the table is the deterministic
policy's (the paper's Table 1 does not say which it used), the stochastic one, as the paper's
Fig. 2 executes it, is reported beside it."""


def plan_evaluations(jobs, kept: dict, protocol: dict, protocol_path: Path, work: Path, here: str,
                     again: bool = False) -> tuple[dict, list[tuple]]:
    """(rows, evals) of the requested runs found in their folders. rows: {(agent, seed, precision):
    ledger record}, a finished run's with its final model's evaluations where the ledger holds them
    (the same model on the same protocol, reused unless ``again``), a running one's with its series
    only, unless the ledger holds a finished result of it (a restart does not erase it). evals:
    [(key, ledger slot, ``EvalJob``, the ledger's episodes of it or None)], the evaluations to run.
    Reads, writes nothing: the dry run prints this plan, ``evaluate_final_models`` carries it out."""
    sha = digest(protocol)
    rows, evals = {}, []
    for job in jobs:
        record = learned_record(job, here)
        if record is None:
            continue
        key = (job.agent, job.seed, record["precision"])
        old = kept.get(key, {})
        if not record["finished"]:
            if not old.get("splits"):
                rows[key] = record
            continue
        model = job.folder() / f"{job.agent}.cleanrl_model"
        record.update(model_sha256=file_digest(model), protocol_sha256=sha, evaluation_code=evaluation_code(job.agent))
        same = (old.get("model_sha256") == record["model_sha256"] and old.get("protocol_sha256") == sha
                and evaluation_of(old.get("evaluation_code")) == record["evaluation_code"])  # fmt: skip
        if old.get("splits") and not same and old.get("model_sha256") == record["model_sha256"]:
            print(f"{job.agent} seed {job.seed}: the ledger's evaluations of this model were made by "
                  f"{_made_by(old.get('evaluation_code'))}, not by this code: evaluated again")  # fmt: skip
        rows[key] = record
        for mode, slot in EVAL_MODES.items():  # the deterministic policy and the stochastic one
            recorded = old.get(slot) if same else None  # this model's episodes on this protocol
            if recorded and not again:
                print(f"{job.agent} seed {job.seed}: the {mode} evaluation of this model on this protocol is in "
                      "the ledger, reused")  # fmt: skip
                record[slot] = recorded
                continue
            out = work / f"eval_{job.agent}_{job.seed}_{mode}_{record['model_sha256']}.json"
            log = work / f"eval_{job.agent}_{job.seed}_{mode}.log"
            evals.append((key, slot, EvalJob(job.agent, job.seed, model, protocol_path, out, log, mode=mode), recorded))
    return rows, evals


def evaluation_code(agent: str) -> dict:
    """What makes a learned row's evaluation besides its model and protocol, part of its cache key:
    the package version, the digest of the code that runs it (nonprehensile_gym, nonprehensile_rl and
    the agent's file: ``code_digest``) and the rule of the policy's generator."""
    from benchmarks.common import code_digest, package_version
    from nonprehensile_rl.evaluation import POLICY_STREAMS

    return {"package_version": package_version(),
            "code_sha256": code_digest("nonprehensile_gym", "nonprehensile_rl", f"agents/{agent}.py"),
            "policy_streams": POLICY_STREAMS}  # fmt: skip


def _made_by(made: dict | None) -> str:
    made = evaluation_of(made)
    return (f"package {made['package_version'] or '(not recorded)'}, code {made['code_sha256'] or '(not recorded)'}, "
            f"policy streams {made['policy_streams'] or '(not recorded)'}")  # fmt: skip


def training_hours(book: dict, agent: str) -> list[float]:
    """The wall times (h) of the ledger's finished runs of ``agent``, shortest first."""
    return sorted(r["wall_time_s"] / 3600 for r in book["runs"]
                  if r["agent"] == agent and r.get("finished") and r.get("wall_time_s"))  # fmt: skip


def episode_seconds(row: dict | None) -> float | None:
    """The mean wall time (s) of a reference row's recorded episodes, or None where it has none."""
    times = [t for split in (row or {}).get("splits", {}).values() for t in split.get("wall_s") or [] if t is not None]
    return sum(times) / len(times) if times else None


def duration(seconds: float) -> str:
    return f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{max(seconds / 60, 1):.0f} min"


def ledger_only(jobs: list, book: dict) -> list:
    """The jobs not to train: runs without a folder in ``--runs-dir`` whose (agent, seed) the ledger
    holds finished and evaluated (a result made elsewhere, that training anew would replace with
    another run of the same seed)."""
    done = {(r["agent"], r["seed"]) for r in book["runs"] if r.get("splits")}
    return [job for job in jobs if job.folder() is None and (job.agent, job.seed) in done]


def evaluate_final_models(a, jobs, kept: dict, protocol: dict, protocol_path: Path, work: Path, here: str,
                          again: bool = False) -> dict:
    """{(agent, seed, precision): ledger record} of the requested runs found in their folders
    (``plan_evaluations``), with the evaluations it plans run through the launcher; an episode
    evaluated again is compared with the ledger's (``compare_episodes``)."""
    rows, evals = plan_evaluations(jobs, kept, protocol, protocol_path, work, here, again)
    status = launchers.launch_from(a, [e for _, _, e, _ in evals], poll_s=1.0) if evals else {}
    for key, slot, job, recorded in evals:
        if status.get(job.name) != 0 or not job.out.is_file():
            print(f"{job.name}: failed (exit {status.get(job.name)}; log {job.log}): not in the table")
            rows[key]["eval_failed"] = True  # evaluated again by the next run
            continue
        results = json.loads(job.out.read_text())["results"]
        for split, res in results.items():
            if [list(x) for x in zip(res["objects"], res["seeds"])] != protocol[split]:
                raise SystemExit(f"{job.out}: its {split} episodes are not the protocol's")
            res["distance"] = [round(d, 5) for d in res["distance"]]
        if recorded:
            compare_episodes(job.name, split_episodes(recorded), split_episodes(results))
        rows[key][slot] = results
    return rows


def reference_row(kind: str, config: dict, wanted: dict, old: dict | None, planner: dict, workers: int,
                  again: bool = False):
    """(the ledger's row of a reference policy on the episodes ``wanted`` ({split: [[object, seed],
    ...]}), or None for none; {(split, object, seed): record} of the episodes run now). The ledger's
    episodes of the same ``config`` are reused, the others run (``reference_episode``); ``again``: all
    run, and compared with the ledger's (``compare_episodes``)."""
    cached = cached_episodes(old, config)
    if again:
        before, cached = cached, {}
    todo = [(kind, config["env_id"], config["object_set"], split, name, seed, config["num_points"],
             config["camera_resolution"], planner)
            for split, rows in wanted.items() for name, seed in rows if (split, name, seed) not in cached]  # fmt: skip
    if todo:
        note = stale_note(old, config)
        print(f"{REFERENCE_NAMES[kind]}: {len(todo)} episodes to run ({len(cached)} cached)"
              + (f"; {note}" if note else ""), flush=True)  # fmt: skip
    found = {(r["split"], r["object"], r["seed"]): r for r in run_references(todo, workers)}
    if again:
        compare_episodes(REFERENCE_NAMES[kind], before, found)
    cached.update(found)
    if not wanted:
        return None, found
    row = {"config": config, "episodes_run": {s: len(v) for s, v in wanted.items()},
           "splits": {s: reference_split([cached[(s, n, sd)] for n, sd in v]) for s, v in wanted.items()}}  # fmt: skip
    return row, found


def compare_episodes(name: str, before: dict, now: dict) -> bool:
    """Whether the episodes evaluated again (``now``, {key: {"success", "distance", ...}}) repeat the
    ledger's (``before``, the same keys where recorded) in success and final distance; prints which
    differ. The env and the evaluation are deterministic, so a difference means another machine's
    floating point or changed code: the new record replaces the old either way."""
    keys = [k for k in now if k in before]
    differ = [k for k in keys if (now[k]["success"], round(now[k]["distance"], 5))
              != (before[k]["success"], round(before[k]["distance"], 5))]  # fmt: skip
    if differ:
        print(f"{name}: {len(differ)} of {len(keys)} episodes evaluated again DIFFER from the ledger's, e.g. "
              + ", ".join(f"{k}: {before[k]['success']:.0f}/{before[k]['distance']:.5f} -> "
                          f"{now[k]['success']:.0f}/{now[k]['distance']:.5f}" for k in differ[:3]), flush=True)  # fmt: skip
    else:
        print(f"{name}: the {len(keys)} episodes evaluated again repeat the ledger's, success and final distance",
              flush=True)  # fmt: skip
    return not differ


def split_episodes(splits: dict) -> dict:
    """{(split, object, seed): {"success", "distance"}} of a row's splits ({split: {"objects", "seeds",
    "success", "distance", ...}})."""
    return {(split, name, seed): {"success": ok, "distance": d} for split, r in splits.items()
            for name, seed, ok, d in zip(r["objects"], r["seeds"], r["success"], r["distance"])}  # fmt: skip


def episode_table(protocol: dict, found: dict, old: dict) -> dict:
    """{split: [[object, seed, category, needs a face change, start tilt deg], ...]} in protocol order:
    from the pusher's episodes run now (``found``) or the ledger's table (``old``). The start and the
    goal of an episode are its seed's, whatever the policy and the number of points (tested), so the
    pusher's resets describe every row's episodes."""
    known = {(s, e[0], e[1]): e for s, rows in old.items() for e in rows}
    table = {}
    for split, rows in protocol.items():
        table[split] = []
        for name, seed in rows:
            r = found.get((split, name, seed))
            entry = [name, seed, r["category"], r["needs_face_change"], r["start_tilt_deg"]] if r else known.get(
                (split, name, seed))
            if entry is None:
                raise SystemExit(f"no face-change record of {split} {name} seed {seed} in the ledger: remove it and "
                                 "run again")  # fmt: skip
            table[split].append(entry)
    return table


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else list(argv)
    extra = argv[argv.index("--") + 1 :] if "--" in argv else []
    argv = argv[: argv.index("--")] if "--" in argv else argv
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--budget", default="cpu", choices=list(BUDGETS), help="what the runs learn with (above)")
    parser.add_argument("--agents", nargs="+", default=list(HYBRID_AGENTS), choices=HYBRID_AGENTS)
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    launchers.add_arguments(parser, "runs (and evaluations) at once; the references' worker processes")
    parser.add_argument("--episodes", type=int, default=None, help="protocol episodes per split (default: the budget's, 200)")
    parser.add_argument("--planner-episodes", type=int, default=None,
                        help="the planner's episodes per split, the first of the protocol (default: the budget's; "
                             "all but for smoke); 0: no planner row")  # fmt: skip
    parser.add_argument("--runs-dir", type=Path, default=ROOT / "runs",
                        help="the runs folder, named runs (the agents write runs/<run> under its parent); default runs/")
    parser.add_argument("--ledger-dir", type=Path, default=None,
                        help="where table1_<budget>.json goes (default docs/results/; smoke: <runs-dir>/table1_smoke/)")
    parser.add_argument("--plot", type=Path, default=None,
                        help="the learning curves (default: table1_<budget>.png beside the ledger folder)")
    parser.add_argument("--no-train", action="store_true", help="launch no training: evaluate what has finished")
    parser.add_argument("--reevaluate", nargs="+", default=[], choices=["learned", *REFERENCES],
                        help="evaluate these rows again although the ledger holds their episodes (the requested "
                             "agents' final models, the pusher, the planner), and say whether each episode "
                             "repeats the ledger's")  # fmt: skip
    parser.add_argument("--dry-run", action="store_true", help="print what would run; launch and write nothing")
    a = parser.parse_args(argv)
    launchers.check_arguments(parser, a)
    budget = BUDGETS[a.budget]
    episodes = budget.episodes if a.episodes is None else a.episodes
    if episodes < 1:
        parser.error(f"--episodes must be >= 1, got {episodes}")
    planner_n = budget.planner_episodes if a.planner_episodes is None else a.planner_episodes
    if planner_n is not None and planner_n < 0:
        parser.error(f"--planner-episodes must be >= 0, got {planner_n}")
    planner_n = episodes if planner_n is None else min(planner_n, episodes)
    runs_dir = a.runs_dir.resolve()
    if runs_dir.name != "runs":
        parser.error(f"--runs-dir must be a folder named runs (the agents write runs/<run> under their working "
                     f"folder, its parent), got {a.runs_dir}")  # fmt: skip
    ledger_dir = a.ledger_dir or (runs_dir / f"table1_{a.budget}" if budget.ledger_in_runs else ROOT / "docs" / "results")
    ledger = ledger_file(ledger_dir, a.budget)
    plot = a.plot or Path(ledger_dir).resolve().parent / f"table1_{a.budget}.png"
    work = runs_dir / f"table1_{a.budget}"

    from nonprehensile_gym.objects import load_object_set
    from nonprehensile_gym.policies import OracleSearchPolicy

    object_set = object_set_of(extra)
    objects = load_object_set(object_set)
    protocol = protocol_episodes({s: objects.names(s) for s in SPLITS}, episodes)
    protocol_sha = digest(protocol)
    protocol_path = work / f"protocol_{episodes}.json"
    jobs = training_jobs(a.budget, a.agents, a.seeds, extra, runs_dir)
    book = read_ledger(ledger, ENV_ID)
    kept = {run_key(r): r for r in book["runs"]}
    here = learning.machine()
    elsewhere = ledger_only(jobs, book)
    to_train = [job for job in jobs if job not in elsewhere]
    planner = OracleSearchPolicy(**budget.planner)  # the planner's arguments as it resolves them (k_max)
    planner_config = {k: getattr(planner, k) for k in ("k", "k_max", "gap_share", "beam", "k2", "tilt_weight", "mix",
                                                       "overshoot")}
    env_config = {"env_id": ENV_ID, "object_set": object_set, "num_points": budget.num_points,
                  "camera_resolution": budget.camera_resolution, **reference_code()}  # fmt: skip
    refs = book.get("references", {})
    ref_plan = {
        "scripted_pusher": ({**env_config, "protocol_sha256": protocol_sha}, protocol),
        "oracle_planner": ({**env_config, "planner": planner_config},
                           {s: rows[:planner_n] for s, rows in protocol.items()} if planner_n else {}),
    }
    command = "python benchmarks/table1.py " + " ".join(argv + (["--", *extra] if extra else []))

    print(f"Table 1 protocol, budget {a.budget}: {budget.text}")
    print(f"protocol: {episodes} episodes per split ({', '.join(f'{s} {len(objects.names(s))} objects' for s in protocol)}),"
          f" sha256 {protocol_sha}, file {protocol_path}; ledger {ledger}")  # fmt: skip

    if a.dry_run:
        # the estimate: training from the ledger's finished runs of the agent, an evaluation episode at the
        # pusher's episode time (the simulation dominates both), a reference's at its recorded ones
        seconds, unknown = 0.0, []
        protocol_n = sum(len(v) for v in protocol.values())
        per_eval = episode_seconds(refs.get("scripted_pusher"))
        print("\ntraining (launcher %s):" % a.launcher)
        for job in jobs:
            if job in elsewhere:
                print(f"  {job.name}: {LEDGER_ONLY_NOTE}")
                continue
            cmd = job.command()
            print(f"  {job.name}: " + ("$ " + " ".join(cmd) if cmd else job.skip_note()))
            if cmd and not a.no_train:
                hours = training_hours(book, job.agent)
                if hours:
                    seconds += 3600 * hours[len(hours) // 2] + (per_eval or 0.0) * protocol_n * len(EVAL_MODES)
                    print(f"    about {hours[len(hours) // 2]:.1f} h (the ledger's finished runs of {job.agent}: "
                          f"{hours[0]:.1f}-{hours[-1]:.1f} h), then its evaluations")  # fmt: skip
                else:
                    unknown.append(job.name)
            if cmd is None and not job.finished():
                print(f"    its command when it is started again: $ {' '.join(job.base_command())}"
                      + (f" --resume {job.folder() / 'checkpoint.pt'}" if job.folder() else ""))  # fmt: skip
        print("evaluations:")
        planned, evals = plan_evaluations(jobs, kept, protocol, protocol_path, work, here,
                                          again="learned" in a.reevaluate)
        for job in jobs:
            key = next((k for k in planned if k[:2] == (job.agent, job.seed)), None)
            if job in elsewhere:
                print(f"  {job.agent} seed {job.seed}: the ledger's evaluations (its model is not here)")
            elif key is None and job.finished():
                print(f"  {job.agent} seed {job.seed}: its folder holds no readable record, not evaluated")
            elif key is None or not planned[key]["finished"]:
                print(f"  {job.agent} seed {job.seed}: after its run finishes")
        for _, _, job, recorded in evals:
            print(f"  {job.name}: $ {' '.join(job.command())}" + ("  (again: compared with the ledger's)" if recorded else ""))
            if per_eval is None:
                unknown.append(job.name)
            seconds += (per_eval or 0.0) * protocol_n
        for kind, (config, wanted) in ref_plan.items():
            cached = {} if kind in a.reevaluate else cached_episodes(refs.get(kind), config)
            todo = sum((s, n, sd) not in cached for s, rows in wanted.items() for n, sd in rows)
            total = sum(len(v) for v in wanted.values())
            note = stale_note(refs.get(kind), config)
            print(f"{REFERENCE_NAMES[kind]}: {total} episodes, {total - todo} cached in the ledger, {todo} to run"
                  + (" (again: compared with the ledger's)" if kind in a.reevaluate and refs.get(kind) else "")
                  + (f" ({note})" if note and wanted else ""))  # fmt: skip
            if todo and episode_seconds(refs.get(kind)) is None:
                unknown.append(REFERENCE_NAMES[kind])
            seconds += todo * (episode_seconds(refs.get(kind)) or 0.0) / max(a.jobs, 1)
        parallel = min(a.jobs, max(len(to_train), 1))
        print(f"estimated time: about {duration(seconds / parallel)} with --jobs {a.jobs} "
              f"({duration(seconds)} of work)" if seconds else "estimated time: nothing to run", end="")
        print(f"; not estimated (no timed record in the ledger): {', '.join(unknown)}" if unknown else "")
        if elsewhere:
            print("the ledger holds rows that are not trained again: --ledger-dir DIR (a new folder) reproduces the "
                  "table from scratch")  # fmt: skip
        print("dry run: nothing launched, nothing written")
        return

    # the protocol, written once
    work.mkdir(parents=True, exist_ok=True)
    if not protocol_path.is_file():
        protocol_path.write_text(json.dumps({"rule": PROTOCOL_RULE, "object_set": object_set, "sha256": protocol_sha,
                                             "episodes": protocol}))  # fmt: skip
    elif json.loads(protocol_path.read_text())["episodes"] != protocol:
        raise SystemExit(f"{protocol_path}: holds other episodes than this protocol's; remove it")

    with launchers.session(a):  # one Ray (with --launcher ray) for the training and the evaluations
        # training (finished runs skipped, killed ones resumed)
        for job in elsewhere:
            print(f"{job.name}: {LEDGER_ONLY_NOTE}", flush=True)
        trained = {} if a.no_train else launchers.launch_from(a, to_train, poll_s=2.0 if a.budget == "smoke" else 5.0)
        # the final models on the protocol
        rows = evaluate_final_models(a, jobs, kept, protocol, protocol_path, work, here,
                                     again="learned" in a.reevaluate)
    # the references on the same episodes
    info = {}
    for kind, (config, wanted) in ref_plan.items():
        refs[kind], found = reference_row(kind, config, wanted, refs.get(kind), planner_config, a.jobs,
                                          again=kind in a.reevaluate)
        if kind == "scripted_pusher":
            info = found
        if refs[kind] is None:
            del refs[kind]

    header = {"env_id": ENV_ID, "kind": "table1", "budget": a.budget, "budget_text": budget.text, "command": command,
              "machine": here, **{k: env_config[k] for k in ("package_version", "code_sha256")}, "protocol": {"episodes_per_split": episodes, "sha256": protocol_sha,
                                            "rule": PROTOCOL_RULE, "object_set": object_set},
              "paper": PAPER}  # fmt: skip
    with ledger_lock(work):  # another command may have written its rows since this one read the ledger
        book = merge_into(read_ledger(ledger, ENV_ID), header, rows, refs, protocol, info)
        write_ledger(ledger, book)
    print(f"wrote {ledger}\n")
    print("\n".join(markdown(book)))
    if any(r.get("eval_success") for r in book["runs"]):
        import subprocess

        pusher = next((r for r in book["summary"]["rows"] if r["method"] == "scripted_pusher"), None)
        cmd = [sys.executable, str(ROOT / "scripts" / "plot_curves.py"), str(ledger), "--env-id", ENV_ID,
               "--out", str(plot), "--budget",
               f"budget {a.budget}: {budget.label}; scripted pusher: the protocol's train episodes"]  # fmt: skip
        if pusher and "train" in pusher["splits"]:
            cmd += ["--scripted", f"{pusher['splits']['train']['rate']:.2f}"]
        subprocess.run(cmd, check=False)
    failed = [name for name, code in trained.items() if code != 0]
    failed += [f"evaluation {agent} seed {seed}" for (agent, seed, _), r in rows.items() if r.get("eval_failed")]
    if failed:  # the table holds the others; a rerun continues the failed runs from their checkpoints
        raise SystemExit(f"failed: {', '.join(failed)} (logs in {runs_dir} and {work})")


LEDGER_ONLY_NOTE = ("finished and evaluated in the ledger, its run folder is not here: not trained again (to "
                    "reproduce the table from scratch, give --ledger-dir a new folder)")  # fmt: skip

PROTOCOL_RULE = ("episode i of a split: object k = i mod (objects), repeat r = i div (objects), reset seed "
                 "SeedSequence([split index (train 0, unseen_instance 1, unseen_category 2), k, r]).generate_state(1)[0]")  # fmt: skip


if __name__ == "__main__":
    from benchmarks.table1 import main as main_  # the jobs' classes by their module's name (Ray pickles them)

    main_()
