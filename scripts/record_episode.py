"""Record one episode as a GIF or MP4, with the pokes visible and the goal as a ghost.

    MUJOCO_GL=egl python scripts/record_episode.py --env-id PoseAlignCubePlanar-v0 \\
        --policy scripted --out episode.gif
    MUJOCO_GL=egl python scripts/record_episode.py --env-id PoseAlign6D-v0 --policy random --out episode.mp4

Frames: the scene after reset, then for each step the frames rendered DURING the poke
(``render_poke_fps`` frames per simulated second: approach, pushes, retreat, settling),
then the scene after it. The video plays ``--speed`` times faster than simulated time.
Recording does not change the episode (tested).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np

import nonprehensile_gym  # noqa: F401  (registers the ids)
from nonprehensile_gym.policies import planar_push_policy
from nonprehensile_gym.rendering import save_video

POLICIES = ("scripted", "random")


def record(env_id: str, policy: str, seed: int, fps: float, size: tuple[int, int], **env_kwargs) -> tuple[list, dict]:
    """Frames (H, W, 3) uint8 of one episode and its last info."""
    if policy not in POLICIES:
        raise ValueError(f"policy: unknown {policy!r}; valid: {list(POLICIES)}")
    env = gym.make(env_id, render_mode="rgb_array", render_size=size, render_poke_fps=fps, include_normals=True,
                   **env_kwargs)  # fmt: skip
    rng = np.random.default_rng(seed)
    env.action_space.seed(seed)
    obs, info = env.reset(seed=seed)
    frames = [env.render()]
    done = False
    while not done:
        action = planar_push_policy(obs, rng) if policy == "scripted" else env.action_space.sample()
        obs, _, terminated, truncated, info = env.step(action)
        frames.extend(info["poke_frames"])
        frames.append(env.render())
        done = terminated or truncated
    env.close()
    return frames, info


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env-id", default="PoseAlignCubePlanar-v0")
    parser.add_argument("--policy", choices=POLICIES, default="scripted")
    parser.add_argument("--out", type=Path, default=Path("episode.gif"), help=".gif or .mp4")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fps", type=float, default=10.0, help="frames per simulated second during a poke")
    parser.add_argument("--speed", type=float, default=2.0, help="playback speed-up over simulated time")
    parser.add_argument("--size", type=int, nargs=2, default=(240, 320), metavar=("H", "W"))
    parser.add_argument("--object-set", default=None, help="e.g. housekeep44 (default: the id's)")
    args = parser.parse_args()
    kwargs = {} if args.object_set is None else {"object_set": args.object_set}
    frames, info = record(args.env_id, args.policy, args.seed, args.fps, tuple(args.size), **kwargs)
    path = save_video(frames, args.out, fps=args.fps * args.speed)
    print(f"{path}: {len(frames)} frames; {info['object']}, success {info['is_success']}, "
          f"final distance {info['distance'] * 100:.1f} cm")


if __name__ == "__main__":
    main()
