"""How a trained policy fails: a face change it cannot undo, or a near miss on the right face.

Replays the agent's own evaluation episodes (reset seed 100000 + k, the objects spread over the
split in blocks as the agents' ``evaluate`` does, so episode k is episode k of
``benchmarks/final_eval.py`` with the same ``--episodes``) with the deterministic policy of a
saved model, and after every poke measures the angle between the object's up direction and the
goal's, both seen in the object frame (``tilt_angle``). Above 20 deg (``FACE_CHANGE_ANGLE``, the
rule of ``primitive.py`` and ``diversity.py``) the object rests on another face than the goal's; on planar goals (start and goal on one face) that is a
face change, which pushing alone cannot undo. Prints per object: episodes, successes, failures
off the goal's face at the end (with the poke that first left it), failures on the goal's face
(with their final distances).

    python benchmarks/face_changes.py runs/<run>/hacman.cleanrl_model --split unseen_category \\
        --objects tape_00 --episodes 96
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
from _scripts import load_script

import nonprehensile_gym  # noqa: F401  (registers the env ids)
from nonprehensile_gym.geometry import FACE_CHANGE_ANGLE, tilt_angle

FACE_ANGLE = float(np.degrees(FACE_CHANGE_ANGLE))
"""deg: above it the object rests on another face than the goal's."""


def face_angle(pose, goal_pose) -> float:
    """deg between the up directions of two poses (x, y, z, qw, qx, qy, qz), each in the object's
    frame: how far apart their resting faces are, whatever the yaw."""
    return float(np.degrees(tilt_angle(np.asarray(pose)[3:7], np.asarray(goal_pose)[3:7])))


def replay(model: Path, split: str, episodes: int, objects: list[str] | None = None) -> list[dict]:
    """Per evaluation episode k (of ``episodes``) whose object is in ``objects`` (None: all):
    {"episode", "object", "success", "distance" (m), "angles" (deg after each poke)}."""
    record_episode = load_script("scripts/record_episode.py")
    policy, env_id, kwargs = record_episode.trained_policy(model)
    env = gym.make(env_id, split=split, **kwargs)
    names = env.unwrapped.task.names  # the split's objects, in the order the agents' evaluate() uses
    if objects is not None and (unknown := sorted(set(objects) - set(names))):
        raise ValueError(f"objects: {unknown} not in the {split!r} split; valid: {list(names)}")
    out = []
    for k in range(episodes):
        name = names[k * len(names) // episodes]  # as the agents' evaluate()
        if objects is not None and name not in objects:
            continue
        obs, info = env.reset(seed=100_000 + k, options={"object": name})
        goal, angles, done = info["goal_pose"], [], False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy(obs))
            angles.append(face_angle(info["object_pose"], goal))
            done = terminated or truncated
        success, distance = bool(info["is_success"]), float(info["distance"])
        out.append({"episode": k, "object": name, "success": success, "distance": distance, "angles": angles})
    env.close()
    return out


def classify(episode: dict) -> str:
    """success | off_face (failed, resting on another face than the goal's) | on_face (failed on it)."""
    if episode["success"]:
        return "success"
    return "off_face" if episode["angles"][-1] > FACE_ANGLE else "on_face"


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model", type=Path, help="a hybrid agent's .cleanrl_model")
    parser.add_argument("--split", default="train", choices=["train", "unseen_instance", "unseen_category"])
    parser.add_argument("--episodes", type=int, default=96, help="evaluation episodes of the split (final_eval's)")
    parser.add_argument("--objects", nargs="+", default=None, help="only these objects (default: all)")
    a = parser.parse_args()
    if a.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {a.episodes}")
    if not a.model.is_file():
        parser.error(f"model: no file at {a.model}")
    eps = replay(a.model, a.split, a.episodes, a.objects)
    print(f"{a.model}: {a.split}, {a.episodes} evaluation episodes, face change above {FACE_ANGLE:.0f} deg")
    print("| object | episodes | success | failed off the goal's face (first left at poke) | failed on it (final distance) |")
    print("|---|---|---|---|---|")
    kinds = [classify(e) for e in eps]
    for name in dict.fromkeys(e["object"] for e in eps):
        mine = [(e, kind) for e, kind in zip(eps, kinds) if e["object"] == name]
        off = [e for e, kind in mine if kind == "off_face"]
        on = [e for e, kind in mine if kind == "on_face"]
        left = [1 + next(i for i, x in enumerate(e["angles"]) if x > FACE_ANGLE) for e in off]
        ok = sum(kind == "success" for _, kind in mine)
        misses = ", ".join(f"{100 * e['distance']:.1f}" for e in on) or "-"
        pokes = ", ".join(map(str, left)) or "-"
        print(f"| {name} | {len(mine)} | {ok} | {len(off)} (poke {pokes}) | {len(on)} ({misses} cm) |")
    on_distance = [e["distance"] for e, kind in zip(eps, kinds) if kind == "on_face"]
    print(
        f"all: {len(eps)} episodes, {kinds.count('success')} successes, {kinds.count('off_face')} failures off"
        f" the goal's face, {kinds.count('on_face')} on it"
        + (f" (median final distance {100 * np.median(on_distance):.1f} cm)" if on_distance else "")
    )


if __name__ == "__main__":
    main()
