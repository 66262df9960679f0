"""Scripted baselines: they prove the task solvable and the primitive sound.

:func:`planar_push_policy` reads only the observation (points, mask, goal flow) and the
contact normals the environment exposes for its own primitive, like a learned agent would
read the point cloud.
"""

from __future__ import annotations

import numpy as np

PUSH_REACH = 0.09
"""Largest displacement of one poke (3 pushes x 3 cm per unit motion), m."""


def planar_push_policy(obs: dict, normals: np.ndarray, rng: np.random.Generator | None = None,
                       overshoot: float = 0.02) -> dict:  # fmt: skip
    """Push the object toward its goal position.

    The goal direction d is the mean horizontal goal flow of the object points. The
    contact point is the one whose outward normal best opposes d (pushing along -n moves
    the object along -n), among points with a mostly horizontal normal in the lower two
    thirds of the object (a push high up tips it over). The motion is d, lengthened by
    ``overshoot`` (m) because the finger starts at the surface, in units of ``PUSH_REACH``.

    Args:
        obs: the observation dict; normals: (N, 3) outward normals of its N object points.
        rng: breaks ties among equally good points (None: the first).
    Returns:
        An action dict of the environment.
    """
    n = len(normals)
    points = obs["points"][:n].astype(np.float64)
    flow = obs["goal_flow"][:n].astype(np.float64)
    d = flow.mean(axis=0)
    d[2] = 0.0
    dist = float(np.linalg.norm(d))
    if dist < 1e-6:
        return {"location": 0, "motion": np.zeros(3, np.float32)}
    direction = d / dist
    z = points[:, 2]
    low = z <= z.min() + (z.max() - z.min()) * 2.0 / 3.0
    horizontal = np.abs(normals[:, 2]) < 0.5
    score = normals @ direction  # -1: the normal points straight away from the goal
    score = np.where(low & horizontal, score, score + 2.0)
    best = np.flatnonzero(score <= score.min() + 1e-3)
    location = int(best[0] if rng is None else rng.choice(best))
    motion = direction * min((dist + overshoot) / PUSH_REACH, 1.0)
    return {"location": location, "motion": motion.astype(np.float32)}


def evaluate(env, policy, episodes: int, seed: int) -> dict:
    """Run ``policy(obs, normals, rng)`` for ``episodes`` episodes of a Gymnasium env made
    by ``gymnasium.make`` (TimeLimit-wrapped). Returns success rate and mean final distance."""
    rng = np.random.default_rng(seed)
    successes, distances, steps = [], [], []
    for k in range(episodes):
        obs, info = env.reset(seed=seed + k)
        done, t = False, 0
        while not done:
            normals = env.unwrapped.task.episode.object_normals
            obs, _, terminated, truncated, info = env.step(policy(obs, normals, rng))
            done, t = terminated or truncated, t + 1
        successes.append(bool(info["is_success"]))
        distances.append(info["distance"])
        steps.append(t)
    return {
        "episodes": episodes,
        "success_rate": float(np.mean(successes)),
        "mean_final_distance": float(np.mean(distances)),
        "mean_steps": float(np.mean(steps)),
    }
