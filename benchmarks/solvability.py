"""Is the task solvable? The oracle search planner's success within 10 pokes.

    python benchmarks/solvability.py --object-set procedural44 --episodes-per-object 1 --k 48

The planner (``nonprehensile_gym.policies.OracleSearchPolicy``) is PRIVILEGED: it uses the
simulator itself as its model (save the state, simulate K candidate pokes, restore, keep the
best; optionally a beam over 2-poke sequences). Its success rate is an upper reference for
the poke primitive, not a baseline for learned agents.

Tasks (``--tasks``):
- ``6d``: every object of the set (split "all", as ``PoseAlignAll6D-v0``), 6D goals;
- ``planar``: every object of the set, planar goals (``PoseAlignPlanar-v0`` with split "all");
- ``cube-6d``, ``cube-planar``: the cube (``PoseAlignCube6D-v0``, ``PoseAlignCubePlanar-v0``).

Episodes: for object number j (index order of the set) and repeat e, the episode seed is
``seed + 1000 * j + e`` (the env's reset seed; the planner draws from that seed's policy branch,
``nonprehensile_rl.evaluation.policy_streams``, never the env's stream); the cube tasks run
``--cube-episodes`` episodes with seeds ``seed + e``. Each episode has at most 10 pokes
(the registered ids' ``max_episode_steps``) and ends on success (distance < 3 cm).

Default budget: K = 48 candidate pokes per step, no beam (greedy), score = distance +
0.5 * tilt * r (see the planner), i.e. 48 simulated pokes per step and 480 per
episode, plus escalation: a step that found no improvement on the current state draws K more,
up to ``--k-max`` in all (default 4 K = 192: at most 1,920 per episode; ``--k-max 48`` turns
it off); near the goal a batch must also close ``--gap-share`` (default 0.5) of the way to the
success distance, at most 1 cm, to count as an improvement.
``--beam B --k2 K2`` adds B * K2 second pokes per step.

Per episode it records: solved, pokes used, final distance (m), the start's and the end's
tilt to the goal (angle between up-vectors in the object frame, deg), whether the goal needs
a face change (start tilt > 45 deg) and whether the episode made one (start-to-end tilt >
45 deg; a lying cylinder rolled about its axis counts too), how much higher the goal's
centre of mass is (a raise onto a higher face), simulated candidate pokes, those of them whose
simulation diverged (the search drops them; counted, they make the planner a soak of the
physics from the states it reaches) and wall time.
``--json PATH`` writes them all; ``--objects`` runs a subset with the same seeds. The
header names the exact code and data measured (git HEAD, sha256 of the package sources and
of the objects' metadata, ``git status``), because the contact model is still changing.

Per category and overall it prints (markdown): episodes, the fraction solved within 10 pokes,
mean pokes of the solved ones, the share of goals that need a face change, the success on
those and on the others.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from benchmarks.common import process_map

REPO = Path(__file__).resolve().parents[1]
MAX_POKES = 10
"""Pokes per episode: the registered ids' max_episode_steps."""

TASKS = {
    "6d": {"split": "all", "goal": "6d"},
    "planar": {"split": "all", "goal": "planar"},
    "cube-6d": {"object_set": "cube", "goal": "6d"},
    "cube-planar": {"object_set": "cube", "goal": "planar"},
}


@dataclass(frozen=True)
class EpisodeSpec:
    task: str
    object_set: str
    object: str
    seed: int


@dataclass
class EpisodeRecord:
    task: str
    object: str
    category: str
    split: str
    seed: int
    solved: bool
    pokes: int  # pokes used (MAX_POKES if not solved)
    start_distance: float  # m
    final_distance: float  # m
    start_tilt_deg: float
    final_tilt_deg: float
    needs_face_change: bool
    goal_raise_mm: float  # goal centre-of-mass height minus the start's, mm (> 3: a raise onto a higher face)
    face_changed: bool
    simulated_pokes: int
    physics_error: str
    wall_s: float
    diverged_candidates: int = 0  # the planner's simulated candidate pokes that diverged (dropped)


_ENVS: dict = {}


def _env(spec: EpisodeSpec, camera_resolution: int, num_points: int):
    """One environment per (task, object) in this worker process (scenes stay compiled)."""
    from nonprehensile_gym.env import PoseAlign6DEnv

    key = (spec.task, spec.object_set, spec.object)
    if key not in _ENVS:
        kwargs = {"split": "all", "object_set": spec.object_set, **TASKS[spec.task]}
        _ENVS[key] = PoseAlign6DEnv(objects=[spec.object], num_points=num_points,
                                    camera_resolution=camera_resolution, **kwargs)  # fmt: skip
    return _ENVS[key]


def run_episode(job: tuple) -> EpisodeRecord:
    """Run the planner on one episode (in a worker: each worker keeps its own envs)."""
    from nonprehensile_gym.geometry import GOAL_FACE_CHANGE_ANGLE, final_tilt_deg, tilt_angle
    from nonprehensile_gym.policies import OracleSearchPolicy
    from nonprehensile_rl.evaluation import policy_streams

    spec, planner_kwargs, camera_resolution, num_points = job
    env = _env(spec, camera_resolution, num_points)
    start = time.perf_counter()
    obs, info = env.reset(seed=spec.seed)
    # the planner's draws come from the episode seed's policy branch, never the env's stream
    policy = OracleSearchPolicy(seed=policy_streams(spec.seed)[0], **planner_kwargs)
    start_quat, goal_quat = info["object_pose"][3:], info["goal_pose"][3:]
    start_z, goal_z = info["object_pose"][2], info["goal_pose"][2]
    start_distance = info["distance"]
    simulated, diverged, pokes = 0, 0, 0
    for pokes in range(1, MAX_POKES + 1):
        action = policy(env, obs)
        simulated += policy.last_search.simulated_pokes
        diverged += policy.last_search.diverged_pokes
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    quat = info["object_pose"][3:]
    return EpisodeRecord(
        task=spec.task, object=info["object"], category=info["category"], split=info["split"], seed=spec.seed,
        solved=bool(info["is_success"]), pokes=pokes, start_distance=float(start_distance),
        final_distance=float(info["distance"]),
        start_tilt_deg=float(np.degrees(tilt_angle(start_quat, goal_quat))),
        final_tilt_deg=final_tilt_deg(info["object_pose"], info["goal_pose"]),
        needs_face_change=bool(tilt_angle(start_quat, goal_quat) > GOAL_FACE_CHANGE_ANGLE),
        goal_raise_mm=float(1000 * (goal_z - start_z)),
        face_changed=bool(tilt_angle(start_quat, quat) > GOAL_FACE_CHANGE_ANGLE),
        simulated_pokes=simulated, physics_error=str(info.get("physics_error", "")),
        wall_s=time.perf_counter() - start, diverged_candidates=diverged,
    )  # fmt: skip


def episode_specs(task: str, object_set: str, episodes_per_object: int, cube_episodes: int, seed: int,
                   only: list[str] | None = None) -> list[EpisodeSpec]:  # fmt: skip
    from nonprehensile_gym.objects import load_object_set

    if task.startswith("cube"):
        return [EpisodeSpec(task, "cube", "cube", seed + e) for e in range(cube_episodes)]
    names = load_object_set(object_set).names("all")
    # the seed depends on the object's index in the whole set, so a subset gives the same episodes
    return [EpisodeSpec(task, object_set, name, seed + 1000 * j + e)
            for j, name in enumerate(names) if only is None or name in only
            for e in range(episodes_per_object)]  # fmt: skip


def _fraction(values) -> str:
    return f"{np.mean(values):.2f}" if len(values) else "-"


def table(records: list[EpisodeRecord]) -> str:
    """Markdown table per category and overall."""
    by_category = defaultdict(list)
    for r in records:
        by_category[r.category].append(r)
    rows = ["| category | episodes | solved <= 10 pokes | mean pokes (solved) | needs face change | "
            "solved (face change) | solved (same face) | made a face change (solved) |",
            "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, group in [*sorted(by_category.items()), ("**overall**", records)]:
        solved = [r.solved for r in group]
        pokes = [r.pokes for r in group if r.solved]
        change = [r for r in group if r.needs_face_change]
        same = [r for r in group if not r.needs_face_change]
        made = [r.face_changed for r in group if r.solved]
        rows.append(f"| {name} | {len(group)} | {_fraction(solved)} | "
                    f"{f'{np.mean(pokes):.1f}' if pokes else '-'} | {len(change)}/{len(group)} | "
                    f"{_fraction([r.solved for r in change])} | {_fraction([r.solved for r in same])} | "
                    f"{sum(made)}/{len(made)} |")  # fmt: skip
    return "\n".join(rows)


def _git(*args: str) -> str:
    try:
        done = subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, check=True)
        return done.stdout.strip()
    except (OSError, subprocess.CalledProcessError) as e:
        return f"(git {' '.join(args)} failed: {e})"


def source_digest() -> str:
    """sha256 (12 hex digits) of the package's Python sources as this process runs them: the
    contact model and the primitive change between commits, and this names the exact state."""
    import hashlib

    import nonprehensile_gym

    h = hashlib.sha256()
    package = Path(nonprehensile_gym.__file__).parent
    for path in sorted(package.rglob("*.py")):  # names relative to the package's parent: installed or not
        h.update(path.relative_to(package.parent).as_posix().encode() + path.read_bytes())
    return h.hexdigest()[:12]


def object_data_digest() -> str:
    """sha256 (12 hex digits) of the committed sets' ``object.json`` files (the stable poses,
    i.e. the 6D goals, are re-derived when the contact model changes)."""
    import hashlib

    h = hashlib.sha256()
    for path in sorted((REPO / "data" / "meshes").glob("*/*/object.json")):
        h.update(path.relative_to(REPO).as_posix().encode() + path.read_bytes())
    return h.hexdigest()[:12]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    parser.add_argument("--object-set", default="procedural44", help="procedural44 | housekeep44 | a folder")
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--episodes-per-object", type=int, default=1)
    parser.add_argument("--cube-episodes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--k", type=int, default=48, help="candidate pokes per step (default 48)")
    parser.add_argument("--beam", type=int, default=0, help="outcomes expanded by a second poke (default 0)")
    parser.add_argument("--k2", type=int, default=16, help="second pokes per expanded outcome (default 16)")
    parser.add_argument("--k-max", type=int, default=None,
                        help="most first pokes per step: while none improves, k more are drawn (default 4 k)")  # fmt: skip
    parser.add_argument("--gap-share", type=float, default=None,
                        help="escalate until a batch also closes this share of the gap to success (default 0.5)")  # fmt: skip
    parser.add_argument("--tilt-weight", type=float, default=0.5, help="tilt term's weight (default 0.5)")
    parser.add_argument("--jobs", type=int, default=1, help="worker processes, each with its own envs")
    parser.add_argument("--num-points", type=int, default=400, help="env num_points (default 400)")
    parser.add_argument("--camera-resolution", type=int, default=128, help="env camera_resolution, px (128)")
    parser.add_argument("--objects", nargs="+", help="only these objects (same seeds as in the full run)")
    parser.add_argument("--json", type=Path, help="write every episode record here")
    args = parser.parse_args()

    from nonprehensile_gym.policies import ESCALATION, GAP_SHARE

    k_max = ESCALATION * args.k if args.k_max is None else args.k_max
    gap_share = GAP_SHARE if args.gap_share is None else args.gap_share
    planner = {"k": args.k, "k_max": k_max, "gap_share": gap_share, "beam": args.beam, "k2": args.k2,
               "tilt_weight": args.tilt_weight}  # fmt: skip
    print(f"oracle search planner (privileged): {planner}; at most {k_max + args.beam * args.k2} simulated "
          f"pokes per step, {MAX_POKES} pokes per episode")  # fmt: skip
    print(f"object set {args.object_set}; {args.episodes_per_object} episode(s) per object, seeds "
          f"{args.seed} + 1000 * object index + repeat; cube: {args.cube_episodes} episodes, seeds "
          f"{args.seed}..{args.seed + args.cube_episodes - 1}; env num_points {args.num_points}, "
          f"camera_resolution {args.camera_resolution}")  # fmt: skip
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores; Python {platform.python_version()}; "
          f"jobs {args.jobs}")  # fmt: skip
    print(f"git HEAD {_git('rev-parse', '--short', 'HEAD')}; package sources sha256 {source_digest()}; "
          f"object data sha256 {object_data_digest()}; "
          f"working tree:\n{_git('status', '--short') or '(clean)'}\n{_git('diff', '--stat')}")
    sys.stdout.flush()

    records: list[EpisodeRecord] = []
    for task in args.tasks:
        specs = episode_specs(task, args.object_set, args.episodes_per_object, args.cube_episodes, args.seed,
                              args.objects)
        jobs = [(s, planner, args.camera_resolution, args.num_points) for s in specs]
        start = time.perf_counter()
        done = []
        with process_map(run_episode, jobs, args.jobs) as results:
            for r in results:  # progress on stderr, so that a long run can be watched (and cut short)
                done.append(r)
                print(f"[{task} {len(done)}/{len(jobs)}] {r.object} seed {r.seed}: solved {r.solved} in "
                      f"{r.pokes}, {100 * r.final_distance:.1f} cm, tilt {r.start_tilt_deg:.0f} -> "
                      f"{r.final_tilt_deg:.0f} deg, "
                      f"{r.wall_s:.1f} s", file=sys.stderr, flush=True)  # fmt: skip
        records += done
        label = task if task.startswith("cube") else f"{task} ({args.object_set})"
        print(f"\n### {label}: {len(done)} episodes, {time.perf_counter() - start:.0f} s wall, "
              f"{np.mean([r.simulated_pokes for r in done]):.0f} simulated pokes per episode, "
              f"{sum(r.diverged_candidates for r in done)} of {sum(r.simulated_pokes for r in done)} "
              f"simulated pokes diverged, {sum(bool(r.physics_error) for r in done)} episodes diverged\n")  # fmt: skip
        print(table(done))
        blocked = [r for r in done if not r.solved]
        if blocked:
            print("\nunsolved: " + ", ".join(
                f"{r.object} (start tilt {r.start_tilt_deg:.0f} deg, end tilt {r.final_tilt_deg:.0f} deg, "
                f"goal {r.goal_raise_mm:+.0f} mm higher, "
                f"{100 * r.final_distance:.1f} cm{', ' + r.physics_error if r.physics_error else ''})"
                for r in blocked))  # fmt: skip
        sys.stdout.flush()
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        run = {"planner": planner, "args": {k: str(v) for k, v in vars(args).items()},
               "package_sources_sha256": source_digest(), "object_data_sha256": object_data_digest(),
               "episodes": [asdict(r) for r in records]}
        args.json.write_text(json.dumps(run, indent=1))


if __name__ == "__main__":
    main()
