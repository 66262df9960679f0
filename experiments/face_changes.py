"""How does a trained policy fail: a face change it cannot undo, or a near miss on the right face?

Replays the agent's own evaluation episodes (reset seed 100000 + k, the objects spread over the
split in blocks as the agents' ``evaluate`` does, so episode k is episode k of
``benchmarks/final_eval.py`` with the same ``--episodes``) with the deterministic policy of a
saved model, and after every poke measures the angle between the object's up direction and the
goal's, both seen in the object frame (``tilt_angle``). Above 20 deg (``FACE_CHANGE_ANGLE``, the
rule of ``benchmarks/primitive.py`` and ``experiments/diversity.py``) the object rests on another
face than the goal's; on planar goals (start and goal on one face) that is a face change, which
pushing alone cannot undo. Prints per object: episodes, successes, failures
off the goal's face at the end (with the poke that first left it), failures on the goal's face
(with their final distances), and of those on-face misses how they fall short: the final
translation (the centre of mass's distance to the goal's, cm) and rotation (the angle between the
two orientations, deg: on one face, the yaw left to turn), and the closest the episode came (the
smallest distance after any poke; a success ends the episode, so a miss never came within 3 cm),
how many stalled (``stalled``: their last 5 pokes brought them < 5 mm closer) and how many had no
valid poke at all; and per outcome the share of the pokes that were invalid (``poke_invalid_reason``:
the pre-contact pose in collision or out of the workspace, so the env ran no motion).

    python experiments/face_changes.py runs/<run>/hacman.cleanrl_model --split unseen_category \\
        --objects tape_00 --episodes 96
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np

import nonprehensile_gym  # noqa: F401  (registers the env ids)
from nonprehensile_gym.geometry import FACE_CHANGE_ANGLE, final_tilt_deg, rotation_angle
from nonprehensile_rl.envs import env_kwargs
from nonprehensile_rl.models import load_model

FACE_ANGLE = float(np.degrees(FACE_CHANGE_ANGLE))
"""deg: above it the object rests on another face than the goal's."""


def face_angle(pose, goal_pose) -> float:
    """deg between the up directions of two poses (x, y, z, qw, qx, qy, qz), each in the object's
    frame: how far apart their resting faces are, whatever the yaw."""
    return final_tilt_deg(pose, goal_pose)


def miss_parts(pose, goal_pose) -> tuple[float, float]:
    """How far a pose (x, y, z, qw, qx, qy, qz) is from the goal's: the distance between their
    positions (m) and the rotation angle between their orientations (deg, in [0, 180])."""
    pose, goal_pose = np.asarray(pose, dtype=float), np.asarray(goal_pose, dtype=float)
    translation = float(np.linalg.norm(pose[:3] - goal_pose[:3]))
    return translation, float(np.degrees(rotation_angle(pose[3:7], goal_pose[3:7])))


STALL_POKES, STALL_GAIN = 5, 0.005
"""An episode stalled when its last 5 pokes brought it less than 5 mm (m) closer to the goal."""


def stalled(episode: dict) -> bool:
    """True if the last ``STALL_POKES`` pokes brought the object less than ``STALL_GAIN`` closer
    (the distance after the poke before them less the final one; an episode with no more pokes
    than that counts from its first poke's distance)."""
    d = episode["distances"]
    before = d[-STALL_POKES - 1] if len(d) > STALL_POKES else d[0]
    return before - d[-1] < STALL_GAIN


def invalid_share(episodes: list[dict]) -> float:
    """Share of the episodes' pokes that were invalid (``poke_invalid_reason`` not empty; nan if none)."""
    reasons = [r for e in episodes for r in e["invalid"]]
    return sum(map(bool, reasons)) / len(reasons) if reasons else float("nan")


def replay(model: Path, split: str, episodes: int, objects: list[str] | None = None) -> list[dict]:
    """Per evaluation episode k (of ``episodes``) whose object is in ``objects`` (None: all):
    {"episode", "object", "success", "distance" (m, final), "distances" (m after each poke),
    "angles" (deg after each poke), "invalid" (each poke's ``poke_invalid_reason``, "" for a valid
    poke), "translation" (m, final), "rotation" (deg, final)}."""
    trained = load_model(model)
    env = gym.make(trained.args.env_id, split=split, **env_kwargs(trained.args))
    policy = trained.policy()
    names = env.unwrapped.task.names  # the split's objects, in the order the agents' evaluate() uses
    if objects is not None and (unknown := sorted(set(objects) - set(names))):
        raise ValueError(f"objects: {unknown} not in the {split!r} split; valid: {list(names)}")
    out = []
    for k in range(episodes):
        name = names[k * len(names) // episodes]  # as the agents' evaluate()
        if objects is not None and name not in objects:
            continue
        obs, info = env.reset(seed=100_000 + k, options={"object": name})
        goal, angles, distances, invalid, done = info["goal_pose"], [], [], [], False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy(obs))
            angles.append(face_angle(info["object_pose"], goal))
            distances.append(float(info["distance"]))
            invalid.append(str(info["poke_invalid_reason"]))
            done = terminated or truncated
        success, distance = bool(info["is_success"]), float(info["distance"])
        translation, rotation = miss_parts(info["object_pose"], goal)
        out.append({"episode": k, "object": name, "success": success, "distance": distance,
                    "distances": distances, "angles": angles, "invalid": invalid, "translation": translation, "rotation": rotation})  # fmt: skip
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
    parser.add_argument("--split", nargs="+", default=["train"], choices=["train", "unseen_instance", "unseen_category"],
                        help="one or more splits; the summary lines pool their episodes")  # fmt: skip
    parser.add_argument("--episodes", type=int, default=96, help="evaluation episodes of the split (final_eval's)")
    parser.add_argument("--objects", nargs="+", default=None, help="only these objects (default: all)")
    parser.add_argument("--json", type=Path, default=None, help="also write the episodes' records here")
    a = parser.parse_args()
    if a.episodes < 1:
        parser.error(f"--episodes must be >= 1, got {a.episodes}")
    if not a.model.is_file():
        parser.error(f"model: no file at {a.model}")
    eps = [{**e, "split": split} for split in a.split for e in replay(a.model, split, a.episodes, a.objects)]
    if a.json is not None:
        a.json.write_text(json.dumps([{**e, "kind": classify(e)} for e in eps], indent=1))
    print(f"{a.model}: {', '.join(a.split)}, {a.episodes} evaluation episodes each, face change above {FACE_ANGLE:.0f} deg")
    print("| object | episodes | success | failed off the goal's face (first left at poke) | failed on it (final distance) |")
    print("|---|---|---|---|---|")
    kinds = [classify(e) for e in eps]
    for name in dict.fromkeys(e["object"] for e in eps):  # the splits share no object
        mine = [(e, kind) for e, kind in zip(eps, kinds) if e["object"] == name]
        off = [e for e, kind in mine if kind == "off_face"]
        on = [e for e, kind in mine if kind == "on_face"]
        left = [1 + next(i for i, x in enumerate(e["angles"]) if x > FACE_ANGLE) for e in off]
        ok = sum(kind == "success" for _, kind in mine)
        misses = ", ".join(f"{100 * e['distance']:.1f}" for e in on) or "-"
        pokes = ", ".join(map(str, left)) or "-"
        print(f"| {name} | {len(mine)} | {ok} | {len(off)} (poke {pokes}) | {len(on)} ({misses} cm) |")
    on = [e for e, kind in zip(eps, kinds) if kind == "on_face"]
    print(
        f"all: {len(eps)} episodes, {kinds.count('success')} successes, {kinds.count('off_face')} failures off"
        f" the goal's face, {kinds.count('on_face')} on it"
        + (f" (median final distance {100 * np.median([e['distance'] for e in on]):.1f} cm)" if on else "")
    )
    if on:
        median = lambda key: float(np.median([e[key] for e in on]))  # noqa: E731
        closest = [min(e["distances"]) for e in on]
        print(
            f"on-face misses: median final translation {100 * median('translation'):.1f} cm, rotation"
            f" {median('rotation'):.0f} deg; closest distance median {100 * np.median(closest):.1f} cm;"
            f" {sum(map(stalled, on))} of {len(on)} stalled (< {100 * STALL_GAIN:.1f} cm closer over their last"
            f" {STALL_POKES} pokes); {sum(all(e['invalid']) for e in on)} had no valid poke"
        )
    print(
        "invalid pokes: "
        + ", ".join(f"{kind} {100 * invalid_share([e for e, k in zip(eps, kinds) if k == kind]):.0f} %"
                    for kind in ("success", "off_face", "on_face") if kind in kinds)  # fmt: skip
    )


if __name__ == "__main__":
    main()
