"""The soak: does the simulation stay correct whatever a policy does?

    python benchmarks/soak.py --jobs 2 --json docs/results/soak.json   # both sets, about 10,000 episodes
    python benchmarks/soak.py --object-sets cube --random-episodes 4 --pusher-episodes 1   # a quick look

For every object of each set (``--object-sets``; a set that is not built or imported is
skipped and said so) and every scale of ``SCALE_FACTORS``, environment episodes (random
start, 6D goal; the first ``--max-pokes`` pokes, default 5 of the env's 10, ending earlier on
success or on a diverged simulation: five pokes already take the object from a settled drop
through every kind of state a poke leaves, at half the cost of ten):

- ``--random-episodes`` of uniform random pokes: a uniformly random object point of the
  current observation and a motion uniform in [-1, 1]^3 (what an exploring agent does);
- ``--pusher-episodes`` of the scripted planar pusher (``nonprehensile_gym.policies``).

Every physics step of every poke is watched (through the primitive's frame hook, which only
reads the simulation). Per (object, scale) the soak counts:

- ``diverged``: episodes ended by ``info["physics_error"]`` (the simulation broke);
- ``carried``: pokes whose retreat lifted the object with the finger (as
  ``benchmarks/primitive.py`` defines it: while touched, its lowest point > 1 cm above the
  floor, it and the centre of mass > 2 mm higher than when the retreat began), the
  invariant the gripper promises;
- ``lifted``: pokes that held the object > 1 cm off the floor during the approach or the
  pushes (a push from below can do that physically; reported, not a bug by itself);
- ``teleported``: pokes in which the gripper was teleported while a finger touched anything
  after simulated time had passed (the primitive promises never to);
- ``stuck``: pokes whose retreat found no free direction (the gripper was held, not teleported);
- the deepest finger-object and object-bin penetration (mm) and the fastest object (m/s) of
  any physics step; ``launched``: pokes with the object faster than 1 m/s.

The privileged planner's own episodes (``benchmarks/solvability.py``) report their
divergences in the solvability table.

Seeds: episode e of family f on object j (index in its set) at scale i of set s uses
``SeedSequence([seed, s, j, i, f, e])``, spawned into an environment stream and a policy
stream, so that no policy draw replays the environment's bits and a subset (``--objects``)
gives the same episodes as the full run.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from benchmarks.common import cpu_name, process_map, write_ledger
from benchmarks.primitive import _Monitor, draw_poke

FAMILIES = ("random", "pusher")
LAUNCH_SPEED = 1.0  # m/s
MAX_POKES = 10  # the registered ids' max_episode_steps
COUNTS = ("episodes", "pokes", "valid", "diverged", "carried", "lifted", "teleported", "stuck", "launched")
MAXIMA = ("finger_mm", "floor_mm", "speed")


class _TeleportWatch:
    """Counts teleports of the gripper while a finger touches anything, after simulated
    time has passed since the gripper was last placed: a check of the primitive's promise.
    (The pre-contact test teleports into a pose, reads its contacts and parks at the same
    instant: no dynamics ran, so that is not a teleport while touching.)"""

    def __init__(self, physics):
        self.physics = physics
        self.count = 0
        self._placed_at = -1.0
        self._teleport = physics.teleport_gripper
        physics.teleport_gripper = self

    def __call__(self, position) -> None:
        d = self.physics.raw_data
        if d.time > self._placed_at and self.physics.finger_contacts():
            self.count += 1
        self._teleport(position)
        self._placed_at = d.time


def _cell() -> dict:
    return {**{k: 0 for k in COUNTS}, **{k: 0.0 for k in MAXIMA}}


def soak_object(job: tuple) -> list[dict]:
    """All episodes of one object of one set (a worker's job): one dict per (scale, family)."""
    from nonprehensile_gym.config import TaskConfig
    from nonprehensile_gym.constants import SCALE_FACTORS
    from nonprehensile_gym.policies import planar_push_policy
    from nonprehensile_gym.task import PoseAlignTask

    set_index, object_set, j, name, random_episodes, pusher_episodes, seed, scales, max_pokes = job
    task = PoseAlignTask(TaskConfig(object_set=object_set, split="all", objects=(name,), include_normals=True))
    rows = []
    for i, scale in enumerate(SCALE_FACTORS):
        if scale not in scales:
            continue  # the seeds are per scale index, so the others' episodes are unchanged
        for f, (family, episodes) in enumerate(zip(FAMILIES, (random_episodes, pusher_episodes))):
            cell = {"set": object_set, "object": name, "scale": scale, "family": family, **_cell()}
            for e in range(episodes):
                env_seq, policy_seq = np.random.SeedSequence([seed, set_index, j, i, f, e]).spawn(2)
                env_rng, policy_rng = np.random.default_rng(env_seq), np.random.default_rng(policy_seq)
                obs, _ = task.reset(env_rng, options={"scale": scale})
                physics = task.physics
                watch = _TeleportWatch(physics)
                monitor = _Monitor(physics, task.episode.surface_points)
                cell["episodes"] += 1
                try:
                    for _ in range(max_pokes):
                        if family == "random":
                            location, motion = draw_poke("uniform", policy_rng, task.episode.object_normals)
                            action = {"location": location, "motion": motion.astype(np.float32)}
                        else:
                            action = planar_push_policy(obs, policy_rng)
                        monitor.reset()
                        before = watch.count
                        t = task.step(action, env_rng, frame_hook=monitor.hook)
                        obs = t.observation
                        cell["pokes"] += 1
                        cell["valid"] += bool(t.info["poke_valid"])
                        cell["carried"] += monitor.carry["retreat"]
                        cell["lifted"] += monitor.carry["push"]
                        cell["teleported"] += watch.count > before
                        cell["stuck"] += bool(t.info["poke_stuck"])
                        cell["launched"] += monitor.speed > LAUNCH_SPEED
                        cell["finger_mm"] = max(cell["finger_mm"], 1000 * monitor.finger_depth)
                        cell["floor_mm"] = max(cell["floor_mm"], 1000 * monitor.floor_depth)
                        cell["speed"] = max(cell["speed"], monitor.speed)
                        if "physics_error" in t.info:
                            cell["diverged"] += 1
                            cell.setdefault("errors", []).append(f"episode {e}: {t.info['physics_error']}")
                            break
                        if t.terminated or t.truncated:
                            break
                finally:
                    del physics.teleport_gripper  # the class's method again (the scene is cached)
            rows.append(cell)
    return rows


def _jobs(object_sets: list[str], random_episodes: int, pusher_episodes: int, seed: int,
          only: list[str] | None, scales: tuple[float, ...], max_pokes: int) -> tuple[list[tuple], list[str]]:  # fmt: skip
    from nonprehensile_gym.objects import load_object_set
    from nonprehensile_gym.objects.library import available_sets

    jobs, skipped = [], []
    for s, object_set in enumerate(object_sets):
        if object_set not in available_sets():
            skipped.append(object_set)
            continue
        for j, name in enumerate(load_object_set(object_set).names("all")):
            if only is None or name in only:
                jobs.append((s, object_set, j, name, random_episodes, pusher_episodes, seed, scales, max_pokes))
    return jobs, skipped


def summarize(cells: list[dict], keys: tuple[str, ...]) -> dict[tuple, dict]:
    """Cells merged by ``keys`` (e.g. ("set", "family")): counts added, maxima kept."""
    out: dict[tuple, dict] = defaultdict(_cell)
    for c in cells:
        row = out[tuple(c[k] for k in keys)]
        for k in COUNTS:
            row[k] += c[k]
        for k in MAXIMA:
            row[k] = max(row[k], c[k])
    return dict(out)


def row_of(label: str, c: dict) -> dict:
    return {"set / family": label, "episodes": f"{c['episodes']:,}", "pokes": f"{c['pokes']:,}",
            "diverged": c["diverged"], "carried": c["carried"], "teleported while touching": c["teleported"],
            "lifted while pushing": c["lifted"], "stuck": c["stuck"],
            "max finger / floor penetration, mm": f"{c['finger_mm']:.2f} / {c['floor_mm']:.2f}",
            "fastest object, m/s": f"{c['speed']:.2f}", "launched (> 1 m/s)": c["launched"]}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--object-sets", nargs="+", default=["procedural44", "housekeep44"])
    parser.add_argument("--random-episodes", type=int, default=20, help="per object and scale (default 20)")
    parser.add_argument("--pusher-episodes", type=int, default=3, help="per object and scale (default 3)")
    parser.add_argument("--max-pokes", type=int, default=5,
                        help=f"pokes per episode at most (default 5; the env's episodes have {MAX_POKES})")  # fmt: skip
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--jobs", type=int, default=1, help="worker processes")
    parser.add_argument("--objects", nargs="+", default=None, help="only these objects (same episodes)")
    parser.add_argument("--scales", nargs="+", type=float, default=None,
                        help="only these of the scale factors 0.8-1.2 (same episodes; default all)")  # fmt: skip
    parser.add_argument("--json", type=Path, help="write the ledger here")
    args = parser.parse_args(argv)
    for name in ("random_episodes", "pusher_episodes", "jobs", "max_pokes"):
        low = 1 if name in ("jobs", "max_pokes") else 0
        if getattr(args, name) < low:
            parser.error(f"--{name.replace('_', '-')}: must be >= {low}, got {getattr(args, name)}")
    if args.max_pokes > MAX_POKES:
        parser.error(f"--max-pokes: at most the env's {MAX_POKES}, got {args.max_pokes}")

    import nonprehensile_gym
    from nonprehensile_gym.constants import SCALE_FACTORS

    scales = tuple(SCALE_FACTORS) if args.scales is None else tuple(args.scales)
    if not set(scales) <= set(SCALE_FACTORS):
        parser.error(f"--scales: each must be one of {list(SCALE_FACTORS)}, got {list(scales)}")
    jobs, skipped = _jobs(args.object_sets, args.random_episodes, args.pusher_episodes, args.seed, args.objects,
                          scales, args.max_pokes)
    for s in skipped:
        print(f"object set {s}: not built or imported here, skipped", file=sys.stderr)
    if not jobs:
        print("nothing to soak", file=sys.stderr)
        return 1
    start = time.perf_counter()
    cells: list[dict] = []
    with process_map(soak_object, jobs, args.jobs) as results:
        for k, rows in enumerate(results, 1):
            cells += rows
            c = summarize(rows, ("object",))[(rows[0]["object"],)]
            print(f"[{k}/{len(jobs)}] {rows[0]['set']} {rows[0]['object']}: {c['episodes']} episodes, "
                  f"{c['diverged']} diverged, {c['carried']} carried, {c['teleported']} teleported, "
                  f"{c['finger_mm']:.2f} / {c['floor_mm']:.2f} mm, {c['speed']:.2f} m/s "
                  f"({time.perf_counter() - start:.0f} s)", file=sys.stderr, flush=True)  # fmt: skip
    wall = time.perf_counter() - start
    by_family = summarize(cells, ("set", "family"))
    total = summarize(cells, ())[()]
    runs = [row_of(f"{s} {f}", c) for (s, f), c in sorted(by_family.items())] + [row_of("all", total)]
    errors = [f"{c['set']} {c['object']} x{c['scale']} {c['family']} {m}" for c in cells for m in c.get("errors", [])]
    worst = {k: max(cells, key=lambda c: c[k]) for k in MAXIMA}
    print(f"soak: {total['episodes']:,} episodes, {total['pokes']:,} pokes, {wall / 60:.1f} min wall, "
          f"{args.jobs} job(s), package {nonprehensile_gym.__version__}")  # fmt: skip
    columns = list(runs[0])
    print("| " + " | ".join(columns) + " |\n|" + "---|" * len(columns))
    for r in runs:
        print("| " + " | ".join(str(r[c]) for c in columns) + " |")
    for k, c in worst.items():
        print(f"worst {k}: {c[k]:.2f} on {c['set']} {c['object']} x{c['scale']} ({c['family']})")
    for e in errors:
        print("diverged:", e)
    if args.json:
        book = {
            "env_id": "PoseAlign6D-v0", "kind": "table", "package_version": nonprehensile_gym.__version__,
            "title": "The soak: every object and scale, random pokes and the pusher, every physics step watched",
            "command": "python benchmarks/soak.py " + " ".join(argv if argv is not None else sys.argv[1:]),
            "budget": (f"{args.random_episodes} uniform random-poke and {args.pusher_episodes} scripted-pusher "
                       f"episodes per object and scale ({', '.join(map(str, scales))}), 6D goals, the first {args.max_pokes} "
                       f"pokes of each (fewer on success or divergence); "
                       f"{total['episodes']:,} episodes, {total['pokes']:,} pokes, {wall / 60:.0f} min wall "
                       f"with {args.jobs} process(es)"),
            "machine": f"{cpu_name()}, {os.cpu_count()} cores", "precision": "MuJoCo float64",
            "notes": ("Carried: a retreat lifted the object with the finger; teleported: the gripper moved "
                      "while touching after time had passed; lifted while pushing: held > 1 cm off the floor "
                      "during a push (physical, e.g. a push from below); penetrations and speed: the worst "
                      "physics step. Worst cells: " + "; ".join(
                          f"{k} {c[k]:.2f} ({c['set']} {c['object']} x{c['scale']}, {c['family']})"
                          for k, c in worst.items()) + "."),
            "columns": columns, "runs": runs, "errors": errors, "cells": cells,
        }  # fmt: skip
        write_ledger(args.json, book)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
