"""Success rate of the scripted planar pusher (nonprehensile_gym.policies).

    python benchmarks/scripted_baseline.py --episodes 100

Tasks: cube-planar (PoseAlignCubePlanar-v0), all-objects-planar (all 44 objects of
procedural44, planar goals), for reference all-objects-6d (the pusher does not flip, so it
only solves 6D goals that need no change of resting face), and PoseAlignPlanar-v0 by split
(planar-train: the 32 train objects, as registered; planar-unseen-instance, -category).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym

import nonprehensile_gym  # noqa: F401
from nonprehensile_gym.policies import evaluate, planar_push_policy

TASKS = {
    "cube-planar": ("PoseAlignCubePlanar-v0", {}),
    "all-objects-planar": ("PoseAlignPlanar-v0", {"split": "all"}),
    "all-objects-6d": ("PoseAlign6D-v0", {"split": "all"}),
    # PoseAlignPlanar-v0 as registered (the 32 train objects) and its unseen splits: the levels
    # beside the learning curves of benchmarks/learning.py
    "planar-train": ("PoseAlignPlanar-v0", {}),
    "planar-unseen-instance": ("PoseAlignPlanar-v0", {"split": "unseen_instance"}),
    "planar-unseen-category": ("PoseAlignPlanar-v0", {"split": "unseen_category"}),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--object-set", default="procedural44")
    parser.add_argument("--tasks", nargs="+", choices=list(TASKS), default=list(TASKS))
    args = parser.parse_args()
    print(f"scripted planar pusher, {args.episodes} episodes per task, seeds {args.seed}..")
    print(f"{'task':22s} {'success':>8s} {'final dist (m)':>15s} {'steps':>6s} {'wall (s)':>9s}")
    for label in args.tasks:
        env_id, kwargs = TASKS[label]
        if env_id != "PoseAlignCubePlanar-v0":
            kwargs = {**kwargs, "object_set": args.object_set}
        start = time.perf_counter()
        kwargs = {**kwargs, "include_normals": True}  # the pusher reads the contact normals
        result = evaluate(gym.make(env_id, **kwargs), planar_push_policy, args.episodes, args.seed)
        print(f"{label:22s} {result['success_rate']:8.2f} {result['mean_final_distance']:15.3f} "
              f"{result['mean_steps']:6.1f} {time.perf_counter() - start:9.1f}")  # fmt: skip


if __name__ == "__main__":
    main()
