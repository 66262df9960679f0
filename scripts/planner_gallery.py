"""GIFs and PNG strips of re-orientations found by the oracle search planner.

    python scripts/planner_gallery.py --out docs

Three scenes, each searched for over seeded episodes and then replayed with rendering:
- ``stand_up``: a lying can, bottle, shaker (...) raised onto its end (goal centre of mass
  >= 1 cm higher than the start's), preferably by a poke that presses it against a wall;
- ``cube_side``: the cube turned onto another face (start tilt to the goal > 45 deg);
- ``cup_righted``: a cup or mug on its side or upside down turned upright (the goal's up
  direction is the object frame's +z, the procedural cups' opening).

For each scene: episodes are reset with seeds ``--seed``, ``--seed + 1``, ... on the
scene's objects until one's start and goal fit the scene; the planner
(``OracleSearchPolicy``, privileged) plays it; an episode counts if it succeeds and the
object changed its resting face (tilt from the start > 45 deg; for ``stand_up``, its
centre of mass rose by >= 1 cm in one poke); its key poke is the one that brings the
object onto the goal's face (tilt to the goal from > 45 deg to < 45 deg). Its actions are
then replayed from the same seed with ``render_poke_fps`` (the environment renders frames
DURING each poke, the gripper visible; between steps it is parked out of view) and written
as ``<scene>.gif`` and a strip of the re-orienting poke ``<scene>.png``. A scene that no
episode achieves within ``--max-episodes`` is reported, not faked.

The replay is bit for bit the planned episode (the environment is deterministic, and
rendering only reads the simulation); the script checks that the replay's final distance
equals the planned one.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from nonprehensile_gym.env import PoseAlign6DEnv  # noqa: E402
from nonprehensile_gym.geometry import GOAL_FACE_CHANGE_ANGLE, tilt_angle, up_in_object  # noqa: E402
from nonprehensile_gym.policies import OracleSearchPolicy  # noqa: E402
from nonprehensile_gym.rendering import save_video  # noqa: E402

MAX_POKES = 10
RAISE_HEIGHT = 0.01
"""A stand-up raises the centre of mass by at least this much in one poke, m."""

WALL_NEAR = 0.015
"""The object was against a wall when its bounding sphere was this close to one, m."""

SCENES = {
    "stand_up": {"object_set": "procedural44", "categories": ("can", "bottle", "salt_shaker", "pill_bottle",
                                                                 "canister", "marker", "flashlight")},
    "cube_side": {"object_set": "cube", "categories": ("cube",)},
    "cup_righted": {"object_set": "procedural44", "categories": ("cup", "mug")},
}


@dataclass
class Found:
    scene: str
    object: str
    seed: int
    actions: list
    key_poke: int  # index of the poke that re-oriented the object
    against_wall: bool
    final_distance: float
    tried: int
    env_kwargs: dict  # the replay must build the same env: the reset draws depend on the object list


def _objects(env_kwargs: dict, categories: tuple[str, ...]) -> list[str]:
    from nonprehensile_gym.objects import load_object_set

    objects = load_object_set(env_kwargs["object_set"])
    return [n for n in objects.names("all") if objects[n].category in categories]


def _fits(scene: str, info: dict) -> bool:
    """Whether an episode's start and goal make the scene's re-orientation necessary."""
    start, goal = info["object_pose"], info["goal_pose"]
    tilt = tilt_angle(start[3:], goal[3:])
    if scene == "stand_up":
        return goal[2] - start[2] >= RAISE_HEIGHT and tilt > GOAL_FACE_CHANGE_ANGLE
    if scene == "cube_side":
        return tilt > GOAL_FACE_CHANGE_ANGLE
    upright = up_in_object(goal[3:])[2] > 0.9  # the goal has the opening up
    return upright and tilt > GOAL_FACE_CHANGE_ANGLE


def _wall_gap(env) -> float:
    """Smallest gap between the object's bounding sphere and a wall, m."""
    from nonprehensile_gym.arena import BIN_CENTER, BIN_SIZE

    task = env.unwrapped.task
    radius = float(np.max(np.linalg.norm(task.episode.surface_points, axis=1)))
    xy = task.physics.object_position()[:2] - BIN_CENTER[:2]
    return float(np.min(BIN_SIZE / 2 - np.abs(xy)) - radius)


def find(scene: str, args) -> Found | None:
    """Play seeded episodes of the scene with the planner until one re-orients as wanted."""
    spec = SCENES[scene]
    kwargs = {"object_set": spec["object_set"], "goal": "6d"}
    if spec["object_set"] != "cube":
        kwargs.update(split="all", objects=_objects(kwargs, spec["categories"]))
    env = PoseAlign6DEnv(**kwargs)
    tried, fallback = 0, None
    for seed in range(args.seed, args.seed + args.max_seeds):
        obs, info = env.reset(seed=seed)
        if not _fits(scene, info):
            continue
        tried += 1
        if tried > args.max_episodes:
            break
        # k_max = k: the committed GIFs were found by the planner without escalation
        policy = OracleSearchPolicy(k=args.k, k_max=args.k, beam=args.beam, k2=args.k2, seed=seed)
        start_quat = info["object_pose"][3:]
        actions, key_poke, wall = [], None, False
        for t in range(MAX_POKES):
            before = info["object_pose"].copy()
            gap = _wall_gap(env)
            action = policy(env, obs)
            actions.append(action)
            obs, _, terminated, truncated, info = env.step(action)
            after, goal = info["object_pose"], info["goal_pose"]
            # the key poke brings the object onto the goal's face (for a stand-up: raising it)
            onto_goal_face = (tilt_angle(before[3:], goal[3:]) > GOAL_FACE_CHANGE_ANGLE
                              and tilt_angle(after[3:], goal[3:]) < GOAL_FACE_CHANGE_ANGLE)  # fmt: skip
            raised = after[2] - before[2] >= RAISE_HEIGHT
            if key_poke is None and onto_goal_face and (raised or scene != "stand_up"):
                key_poke, wall = t, gap < WALL_NEAR
            if terminated or truncated:
                break
        face_changed = tilt_angle(start_quat, info["object_pose"][3:]) > GOAL_FACE_CHANGE_ANGLE
        print(f"  {scene}: seed {seed} {info['object']}: solved {info['is_success']}, "
              f"face change {face_changed}, "
              f"key poke {key_poke}, against a wall {wall}, {len(actions)} pokes", flush=True)  # fmt: skip
        if info["is_success"] and face_changed and key_poke is not None:
            found = Found(scene, info["object"], seed, actions, key_poke, wall, info["distance"], tried,
                          kwargs)  # fmt: skip
            if wall or scene != "stand_up":
                return found
            fallback = fallback or found  # a stand-up in the open; keep looking for one at a wall
    return fallback


def render(found: Found, args) -> None:
    """Replay the found actions from the same seed, rendering during every poke."""
    env = PoseAlign6DEnv(render_mode="rgb_array", render_size=tuple(args.size), render_poke_fps=args.fps,
                         **found.env_kwargs)  # fmt: skip
    obs, info = env.reset(seed=found.seed)
    frames = [env.render()]
    key_frames = []
    for t, action in enumerate(found.actions):
        obs, _, terminated, truncated, info = env.step(action)
        frames += info["poke_frames"]
        if t == found.key_poke:
            key_frames = info["poke_frames"]
        frames.append(env.render())  # at rest, the gripper parked
    if info["distance"] != found.final_distance:
        raise RuntimeError(f"{found.scene}: the replay ended at {info['distance']} m, the plan at "
                           f"{found.final_distance} m: the episode is not deterministic")  # fmt: skip
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    hold = [frames[-1]] * int(args.fps)  # one second on the solved pose before the loop restarts
    save_video(frames + hold, out / f"{found.scene}.gif", fps=args.fps)
    picks = np.linspace(0, len(key_frames) - 1, min(args.strip, len(key_frames))).round().astype(int)
    strip = np.concatenate([key_frames[i] for i in picks], axis=1)
    from PIL import Image

    Image.fromarray(strip).save(out / f"{found.scene}.png")
    env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    parser.add_argument("--scenes", nargs="+", default=list(SCENES), choices=list(SCENES))
    parser.add_argument("--out", default="docs")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-seeds", type=int, default=400, help="seeds to reset before giving up")
    parser.add_argument("--max-episodes", type=int, default=12,
                        help="fitting episodes to plan before giving up")  # fmt: skip
    parser.add_argument("--k", type=int, default=48)
    parser.add_argument("--beam", type=int, default=0)
    parser.add_argument("--k2", type=int, default=16)
    parser.add_argument("--fps", type=float, default=20.0, help="frames per simulated second (and GIF speed)")
    parser.add_argument("--size", type=int, nargs=2, default=(360, 480), help="frame height width, px")
    parser.add_argument("--strip", type=int, default=6, help="frames of the key poke in the PNG strip")
    args = parser.parse_args()
    missing = []
    for scene in args.scenes:
        start = time.perf_counter()
        found = find(scene, args)
        if found is None:
            missing.append(scene)
            print(f"{scene}: NOT FOUND within {args.max_episodes} fitting episodes (seeds from {args.seed}, "
                  f"K={args.k}, beam {args.beam})", flush=True)  # fmt: skip
            continue
        render(found, args)
        print(f"{scene}: {found.object}, seed {found.seed}, {len(found.actions)} pokes, re-orienting poke "
              f"{found.key_poke + 1}, against a wall: {found.against_wall}, final distance "
              f"{100 * found.final_distance:.1f} cm, {found.tried} episodes tried, "
              f"{time.perf_counter() - start:.0f} s -> {args.out}/{scene}.gif, .png", flush=True)  # fmt: skip
    sys.exit(1 if missing else 0)


if __name__ == "__main__":
    main()
