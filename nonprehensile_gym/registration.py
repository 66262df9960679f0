"""Gymnasium ids of the benchmark.

| id                                  | objects            | split            | goal   |
|-------------------------------------|--------------------|------------------|--------|
| PoseAlign6D-v0                      | procedural44       | train            | 6d     |
| PoseAlign6D-UnseenInstance-v0       | procedural44       | unseen_instance  | 6d     |
| PoseAlign6D-UnseenCategory-v0       | procedural44       | unseen_category  | 6d     |
| PoseAlignPlanar-v0                  | procedural44       | train            | planar |
| PoseAlignCubePlanar-v0              | cube               | train            | planar |
| PoseAlignCube6D-v0                  | cube               | train            | 6d     |
| PoseAlignAll6D-v0                   | procedural44       | all              | 6d     |

Every id has ``max_episode_steps=10``. Pass ``object_set="housekeep44"`` (once imported) to
any of them for the scanned HACMan objects. The ids are registered when
``nonprehensile_gym`` is imported. Gymnasium 1.x has no plugin entry points any more (0.x's
``gymnasium.envs`` group is gone); its ``module:id`` syntax does the import, so
``gymnasium.make("nonprehensile_gym:PoseAlign6D-v0")`` works without importing the package.
"""

from __future__ import annotations

import gymnasium

ENTRY_POINT = "nonprehensile_gym.env:PoseAlign6DEnv"
MAX_EPISODE_STEPS = 10

ENV_IDS: dict[str, dict] = {
    "PoseAlign6D-v0": {"split": "train", "goal": "6d"},
    "PoseAlign6D-UnseenInstance-v0": {"split": "unseen_instance", "goal": "6d"},
    "PoseAlign6D-UnseenCategory-v0": {"split": "unseen_category", "goal": "6d"},
    "PoseAlignPlanar-v0": {"split": "train", "goal": "planar"},
    "PoseAlignCubePlanar-v0": {"object_set": "cube", "goal": "planar"},
    "PoseAlignCube6D-v0": {"object_set": "cube", "goal": "6d"},
    "PoseAlignAll6D-v0": {"split": "all", "goal": "6d"},
}


def register_envs() -> None:
    """Register every id (idempotent)."""
    for env_id, kwargs in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(env_id, entry_point=ENTRY_POINT, max_episode_steps=MAX_EPISODE_STEPS,
                               kwargs=dict(kwargs))  # fmt: skip
