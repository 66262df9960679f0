"""Record one episode as a GIF or MP4, with the pokes visible and the goal as a ghost.

    python scripts/record_episode.py --env-id PoseAlignCubePlanar-v0 --policy scripted --out episode.gif
    python scripts/record_episode.py --env-id PoseAlign6D-v0 --policy random --out episode.mp4
    # a trained agent's deterministic (evaluation) policy, on the task and object of your choice
    python scripts/record_episode.py --policy runs/<run>/hacman.cleanrl_model \\
        --split unseen_category --object tape_00 --seed 100000 --out tape.gif

On a Linux machine without a display, rendering uses EGL (or OSMesa) unless ``MUJOCO_GL``
says otherwise (``nonprehensile_rl``, imported first, chooses it before MuJoCo is imported).

Frames: the scene after reset, then for each step the frames rendered DURING the poke
(``render_poke_fps`` frames per simulated second: approach, pushes, retreat, settling),
then the scene after it, from the render camera (``rendering.RENDER_VIEW``: the whole bin
floor). The video plays ``--speed`` times faster than simulated time. The frame count printed
is the file's: a GIF merges identical consecutive frames (their display times add up).
Recording does not change the episode (tested). A trained policy (``--policy PATH`` of any hybrid
agent's ``--save-model`` file) acts as in the agent's own evaluation, on the task, point count and
camera it was trained with: seed 100000 + k and ``--object`` give evaluation episode k (tested).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np

import nonprehensile_rl  # noqa: F401  (a program's OpenGL backend, chosen before MuJoCo is imported)
from nonprehensile_gym.policies import planar_push_policy
from nonprehensile_gym.rendering import DEFAULT_SIZE, save_video, video_frame_count

POLICIES = ("scripted", "random")


def trained_policy(path: str | Path):
    """(policy, env id, env kwargs) of a hybrid agent's ``--save-model`` file: policy(obs) -> the
    action its evaluation takes (deterministic), and the task and env arguments it was trained with."""
    from nonprehensile_rl.envs import env_kwargs
    from nonprehensile_rl.models import load_model

    model = load_model(path)
    return model.policy(), model.args.env_id, env_kwargs(model.args)


def record(
    env_id: str, policy, seed: int, fps: float, size: tuple[int, int], obj: str | None = None, **env_kwargs
) -> tuple[list, dict]:
    """Frames (H, W, 3) uint8 of one episode and its last info. policy: "scripted", "random" or a
    callable obs -> action (``trained_policy``); obj: the object to reset to (default: the env's draw)."""
    if not callable(policy) and policy not in POLICIES:
        raise ValueError(f"policy: unknown {policy!r}; valid: {list(POLICIES)} or a .cleanrl_model path")
    env = gym.make(env_id, render_mode="rgb_array", render_size=size, render_poke_fps=fps, include_normals=True,
                   **env_kwargs)  # fmt: skip
    from nonprehensile_rl.evaluation import policy_streams  # the policy's own branch of the episode seed

    policy_seq = policy_streams(seed)[0]
    rng = np.random.default_rng(policy_seq)
    env.action_space.seed(int(policy_seq.generate_state(1)[0]))
    obs, info = env.reset(seed=seed, options=None if obj is None else {"object": obj})
    frames = [env.render()]
    done = False
    while not done:
        if callable(policy):
            action = policy(obs)
        else:
            action = planar_push_policy(obs, rng) if policy == "scripted" else env.action_space.sample()
        obs, _, terminated, truncated, info = env.step(action)
        frames.extend(info["poke_frames"])
        frames.append(env.render())
        done = terminated or truncated
    env.close()
    return frames, info


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env-id", default=None, help="default: the model's task, else PoseAlignCubePlanar-v0")
    parser.add_argument(
        "--policy", default="scripted", help="scripted | random | PATH of a hybrid agent's .cleanrl_model"
    )
    parser.add_argument("--object", default=None, help="the object to reset to, e.g. mug_00 (default: drawn)")
    parser.add_argument(
        "--split", default=None, help="train | unseen_instance | unseen_category (default: the id's, train)"
    )
    parser.add_argument("--out", type=Path, default=Path("episode.gif"), help=".gif or .mp4")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fps", type=float, default=10.0, help="frames per simulated second during a poke")
    parser.add_argument("--speed", type=float, default=2.0, help="playback speed-up over simulated time")
    parser.add_argument("--size", type=int, nargs=2, default=DEFAULT_SIZE, metavar=("H", "W"),
                        help="frame height and width, px (at most 480 640)")  # fmt: skip
    parser.add_argument("--object-set", default=None, help="e.g. housekeep44 (default: the id's)")
    args = parser.parse_args()
    policy, env_id, kwargs = args.policy, "PoseAlignCubePlanar-v0", {}
    if policy not in POLICIES:
        if not Path(policy).is_file():
            parser.error(f"--policy: {policy!r} is neither one of {list(POLICIES)} nor a model file")
        policy, env_id, kwargs = trained_policy(policy)
    env_id = args.env_id or env_id
    if args.object_set is not None:
        kwargs["object_set"] = args.object_set
    if args.split is not None:
        kwargs["split"] = args.split
    frames, info = record(env_id, policy, args.seed, args.fps, tuple(args.size), args.object, **kwargs)
    path = save_video(frames, args.out, fps=args.fps * args.speed)
    print(f"{path}: {video_frame_count(path)} frames ({len(frames)} rendered); {info['object']}, "
          f"success {info['is_success']}, final distance {info['distance'] * 100:.1f} cm")


if __name__ == "__main__":
    main()
