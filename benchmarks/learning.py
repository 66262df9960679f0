"""The learning evidence: the reference agents on a task, several seeds each, then one plot.

Each run is the agent script itself (``python agents/<agent>.py --preset cpu --seed S ...``), so
the figures are those of the files a user runs; TensorBoard runs go to ``runs/``. Afterwards
``scripts/plot_curves.py`` draws success vs env steps (mean and band over seeds) beside the
scripted pusher and the random policy, and a summary (budget, wall time, env steps/s,
updates/s, final success per seed) is written to ``runs/learning_<env_id>.json`` and printed.

    # the CPU setting of the README on the cube (about an hour per run on 2 cores)
    python benchmarks/learning.py --agents hacman hysac --seeds 1 2 3 --env-id PoseAlignCubePlanar-v0
    # then all train objects, planar goals, with the same budget
    python benchmarks/learning.py --agents hacman hysac --seeds 1 2 3 --env-id PoseAlignPlanar-v0
    # only the random policy's level (100 episodes)
    python benchmarks/learning.py --random-baseline --env-id PoseAlignCubePlanar-v0
    # any agent flag after "--", e.g. a shorter budget (say so beside every figure)
    python benchmarks/learning.py --seeds 1 -- --total-timesteps 20000
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def random_policy_success(
    env_id: str, num_points: int, episodes: int, seed: int = 100_000
) -> tuple[float, float]:
    """Success rate and mean final distance of uniformly random pokes (location and motion)."""
    import gymnasium as gym

    import nonprehensile_gym  # noqa: F401

    env = gym.make(env_id, num_points=num_points)
    rng = np.random.default_rng(seed)
    success, distance = [], []
    for ep in range(episodes):
        env.reset(seed=seed + ep)
        done = False
        while not done:
            action = {
                "location": int(rng.integers(num_points)),
                "motion": rng.uniform(-1, 1, 3).astype(np.float32),
            }
            _, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        success.append(float(info["is_success"]))
        distance.append(float(info["distance"]))
    env.close()
    return float(np.mean(success)), float(np.mean(distance))


def last_scalar(run: Path, tag: str) -> float | None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run), size_guidance={"scalars": 0})
    acc.Reload()
    return acc.Scalars(tag)[-1].value if tag in acc.Tags()["scalars"] else None


def main():
    argv = sys.argv[1:]
    extra = argv[argv.index("--") + 1 :] if "--" in argv else []
    argv = argv[: argv.index("--")] if "--" in argv else argv
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--agents", nargs="+", default=["hacman", "hysac"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3])
    parser.add_argument("--env-id", default="PoseAlignCubePlanar-v0")
    parser.add_argument("--preset", default="cpu")
    parser.add_argument(
        "--jobs", type=int, default=1, help="runs at once (1 on a 2-core machine: env + learner)"
    )
    parser.add_argument("--random-baseline", action="store_true", help="only measure the random policy")
    parser.add_argument("--episodes", type=int, default=100, help="episodes of the random policy")
    parser.add_argument("--num-points", type=int, default=200, help="points of the random policy's env")
    a = parser.parse_args(argv)

    summary_path = ROOT / "runs" / f"learning_{a.env_id}.json"
    summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {"runs": []}
    rand = random_policy_success(a.env_id, a.num_points, a.episodes)
    summary["random_policy"] = {"success": rand[0], "final_distance": rand[1], "episodes": a.episodes}
    print(
        f"random policy on {a.env_id}: success {rand[0]:.2f}, final distance {rand[1]:.3f} m ({a.episodes} episodes)"
    )
    if not a.random_baseline:
        queue = [(agent, seed) for seed in a.seeds for agent in a.agents]
        running: list = []
        while queue or running:
            while queue and len(running) < a.jobs:
                agent, seed = queue.pop(0)
                cmd = [
                    sys.executable,
                    str(ROOT / "agents" / f"{agent}.py"),
                    "--preset",
                    a.preset,
                    "--seed",
                    str(seed),
                    "--env-id",
                    a.env_id,
                    *extra,
                ]
                print("$", " ".join(cmd), flush=True)
                before = set((ROOT / "runs").glob(f"{a.env_id}__{agent}__{seed}__*"))
                running.append((agent, seed, cmd, before, time.time(), subprocess.Popen(cmd, cwd=ROOT)))
            time.sleep(5)
            for job in list(running):
                agent, seed, cmd, before, t0, proc = job
                if proc.poll() is None:
                    continue
                running.remove(job)
                new = sorted(set((ROOT / "runs").glob(f"{a.env_id}__{agent}__{seed}__*")) - before)
                run = new[-1] if new else None
                record = {
                    "agent": agent,
                    "seed": seed,
                    "command": " ".join(cmd[1:]),
                    "returncode": proc.returncode,
                    "wall_time_s": round(time.time() - t0, 1),
                    "run": run.name if run else None,
                }
                if run is not None:
                    for key, tag in (
                        ("final_eval_success", "eval/train_success_rate"),
                        ("final_eval_distance_m", "eval/train_final_distance"),
                        ("env_steps_per_s", "charts/SPS"),
                        ("updates_per_s", "charts/updates_per_second"),
                    ):
                        record[key] = last_scalar(ROOT / "runs" / run.name, tag)
                summary["runs"].append(record)
                print(json.dumps(record), flush=True)
                summary_path.parent.mkdir(exist_ok=True)
                summary_path.write_text(json.dumps(summary, indent=1))
    summary_path.parent.mkdir(exist_ok=True)
    summary_path.write_text(json.dumps(summary, indent=1))
    out = ROOT / "docs" / f"learning_{a.env_id}.png"
    subprocess.run(
        [
            sys.executable,
            str(ROOT / "scripts" / "plot_curves.py"),
            str(ROOT / "runs"),
            "--env-id",
            a.env_id,
            "--random",
            f"{rand[0]:.2f}",
            "--out",
            str(out),
            "--budget",
            f"preset {a.preset} {' '.join(extra)}".strip(),
        ],
        check=False,
    )


if __name__ == "__main__":
    main()
