"""Environment benchmark: throughput, where a step's time goes, and what early settling saves.

    python benchmarks/env.py                 # cube and all objects, 1 core, then vector envs
    python benchmarks/env.py --steps 200 --vector-steps 100

Figures (all measured in one run, so ratios are meaningful on a shared machine):
- env steps/s with random valid actions (one process), for the cube and for all objects;
- reset time (including the first compile of each scene, and with the scene cached);
- share of step time in ``mj_step`` (the physics), in the observation (ray casting and
  point-cloud processing) and in the rest (Python: the primitive's control loop, checks);
- the ratio step time / raw physics time: the raw physics ceiling is the same number of
  ``mj_step`` calls alone, timed inside the step;
- settling: mean settle time versus HACMan's fixed 2 s, and the physics steps it saves;
- throughput of ``gymnasium.vector.AsyncVectorEnv`` with 1 and 2 worker processes.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import gymnasium as gym
import mujoco
import numpy as np

import nonprehensile_gym  # noqa: F401
from nonprehensile_gym.constants import TIMESTEP
from nonprehensile_gym.env import PoseAlign6DEnv
from nonprehensile_gym.task import PoseAlignTask

_real_mj_step = mujoco.mj_step


class Timers:
    def __init__(self):
        self.mj_step = 0.0
        self.mj_calls = 0
        self.observation = 0.0

    def install(self):
        timers = self

        def timed_step(*args, **kwargs):
            start = time.perf_counter()
            _real_mj_step(*args, **kwargs)
            timers.mj_step += time.perf_counter() - start
            timers.mj_calls += 1

        original_obs = PoseAlignTask.get_observation

        def timed_obs(task, rng):
            start = time.perf_counter()
            out = original_obs(task, rng)
            timers.observation += time.perf_counter() - start
            return out

        mujoco.mj_step = timed_step
        PoseAlignTask.get_observation = timed_obs
        self._restore = lambda: (setattr(mujoco, "mj_step", _real_mj_step),
                                 setattr(PoseAlignTask, "get_observation", original_obs))  # fmt: skip

    def reset(self):
        self.mj_step, self.mj_calls, self.observation = 0.0, 0, 0.0


def random_action(rng: np.random.Generator, n: int = 400) -> dict:
    return {"location": int(rng.integers(n)), "motion": rng.uniform(-1, 1, 3).astype(np.float32)}


def bench_single(label: str, steps: int, seed: int, timers: Timers, **kwargs) -> dict:
    env = PoseAlign6DEnv(**kwargs)
    rng = np.random.default_rng(seed)
    # warm every scene up once so that compile time is reported apart
    first_resets, cached_resets = [], []
    start = time.perf_counter()
    env.reset(seed=seed)
    first_resets.append(time.perf_counter() - start)
    step_time = obs_time = mj_time = 0.0
    physics_steps = settle_steps = valid = done_steps = 0
    for _ in range(steps):
        action = random_action(rng, env.num_points)
        timers.reset()
        start = time.perf_counter()
        _, _, terminated, truncated, info = env.step(action)
        step_time += time.perf_counter() - start
        obs_time += timers.observation
        mj_time += timers.mj_step
        physics_steps += info["physics_steps"]
        settle_steps += info["settle_steps"]
        valid += info["poke_valid"]
        done_steps += 1
        if terminated or truncated or done_steps % 10 == 0:
            start = time.perf_counter()
            key_count = len(env.task._scenes)
            env.reset()
            elapsed = time.perf_counter() - start
            (first_resets if len(env.task._scenes) > key_count else cached_resets).append(elapsed)
    rest = step_time - obs_time - mj_time
    valid_steps = max(valid, 1)
    return {
        "label": label,
        "steps_per_s": done_steps / step_time,
        "step_ms": 1000 * step_time / done_steps,
        "mj_share": mj_time / step_time,
        "obs_share": obs_time / step_time,
        "rest_share": rest / step_time,
        "ratio_to_raw_physics": step_time / mj_time if mj_time > 0 else float("nan"),  # no valid poke: no physics
        "raw_physics_ms": 1000 * mj_time / done_steps,
        "obs_ms": 1000 * obs_time / done_steps,
        "physics_steps_per_step": physics_steps / done_steps,
        "us_per_physics_step": 1e6 * mj_time / max(physics_steps, 1),
        "valid_share": valid / done_steps,
        "settle_s": settle_steps * TIMESTEP / valid_steps,
        "settle_saved": 1.0 - (settle_steps / valid_steps) / (2.0 / TIMESTEP),
        "reset_first_ms": 1000 * statistics.mean(first_resets),
        "reset_cached_ms": 1000 * statistics.mean(cached_resets) if cached_resets else float("nan"),
    }


def _make(env_id: str):
    def thunk():
        return gym.make(env_id)

    return thunk


def bench_vector(env_id: str, workers: int, steps: int, seed: int) -> float:
    envs = gym.vector.AsyncVectorEnv([_make(env_id) for _ in range(workers)])
    rng = np.random.default_rng(seed)
    envs.reset(seed=seed)
    envs.step({"location": np.zeros(workers, np.int64), "motion": np.zeros((workers, 3), np.float32)})  # warm-up
    start = time.perf_counter()
    for _ in range(steps):
        envs.step({"location": rng.integers(400, size=workers),
                   "motion": rng.uniform(-1, 1, (workers, 3)).astype(np.float32)})  # fmt: skip
    elapsed = time.perf_counter() - start
    envs.close()
    return steps * workers / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=100, help="env steps per single-process configuration")
    parser.add_argument("--vector-steps", type=int, default=40, help="vector steps per worker count")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(f"machine: {platform.machine()} {os.cpu_count()} cores, python {platform.python_version()}, "
          f"mujoco {mujoco.__version__}")  # fmt: skip
    timers = Timers()
    timers.install()
    rows = [
        bench_single("cube (6d)", args.steps, args.seed, timers, object_set="cube", goal="6d"),
        bench_single("all 44 objects (6d)", args.steps, args.seed, timers, split="all", goal="6d"),
    ]
    timers._restore()
    keys = [
        ("steps_per_s", "env steps / s (1 core)", "{:.1f}"),
        ("step_ms", "step time, ms", "{:.1f}"),
        ("raw_physics_ms", "  of it mj_step, ms", "{:.1f}"),
        ("obs_ms", "  of it observation, ms", "{:.1f}"),
        ("mj_share", "share mj_step", "{:.0%}"),
        ("obs_share", "share observation", "{:.0%}"),
        ("rest_share", "share Python / other", "{:.0%}"),
        ("ratio_to_raw_physics", "step / raw physics", "{:.2f}x"),
        ("physics_steps_per_step", "physics steps / env step", "{:.0f}"),
        ("us_per_physics_step", "us / physics step", "{:.1f}"),
        ("valid_share", "valid pokes", "{:.0%}"),
        ("settle_s", "mean settle time, s (HACMan: 2)", "{:.2f}"),
        ("settle_saved", "settling steps saved vs 2 s", "{:.0%}"),
        ("reset_first_ms", "reset incl. compile, ms", "{:.0f}"),
        ("reset_cached_ms", "reset, scene cached, ms", "{:.0f}"),
    ]
    print(f"\n{'':34s}" + "".join(f"{r['label']:>22s}" for r in rows))
    for key, label, fmt in keys:
        print(f"{label:34s}" + "".join(f"{fmt.format(r[key]):>22s}" for r in rows))
    print("\nAsyncVectorEnv (PoseAlignCube6D-v0), total env steps / s:")
    for workers in (1, 2):
        print(f"  {workers} worker(s): {bench_vector('PoseAlignCube6D-v0', workers, args.vector_steps, args.seed):.1f}")


if __name__ == "__main__":
    main()
