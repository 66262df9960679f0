"""Table 1's reference rows, the scripted planar pusher and the privileged planner: one episode per
protocol entry, cached in the ledger under the package version, code digest and policy-stream rule
that made them, and the protocol's episode table (category, face change, start tilt)."""

from __future__ import annotations

import sys
import time

import numpy as np

from benchmarks.pipeline.protocol import REFERENCE_NAMES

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
    from benchmarks.common import process_map

    done = []
    with process_map(reference_episode, jobs, min(workers, len(jobs))) as results:
        for r in results:
            done.append(r)
            print(f"[{jobs[0][0]} {len(done)}/{len(jobs)}] {r['split']} {r['object']} seed {r['seed']}: "
                  f"success {r['success']:.0f}, {100 * r['distance']:.1f} cm, {r['wall_s']:.1f} s",
                  file=sys.stderr, flush=True)  # fmt: skip
    return done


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
