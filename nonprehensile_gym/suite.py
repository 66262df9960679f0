"""The task as a ``dm_env.Environment``, for users of the dm_control / dm_env API.

    from nonprehensile_gym import suite
    env = suite.load("pose_align_6d", task_kwargs={"split": "unseen_instance"}, seed=0)
    timestep = env.reset()
    timestep = env.step({"location": 0, "motion": np.zeros(3)})

Same physics, observations, reward and randomness as the Gymnasium environment (a
``PoseAlign6DEnv`` is the one implementation underneath): with the same seed and actions
both give the same episode. Episodes end with a LAST timestep on success (discount 0),
after ``time_limit`` steps or on a diverged simulation (discount 1: truncation).
"""

from __future__ import annotations

import dm_env
import numpy as np
from dm_env import specs

from nonprehensile_gym.env import PoseAlign6DEnv
from nonprehensile_gym.registration import ENV_IDS, MAX_EPISODE_STEPS

TASKS = {
    "pose_align_6d": ENV_IDS["PoseAlign6D-v0"],
    "pose_align_6d_unseen_instance": ENV_IDS["PoseAlign6D-UnseenInstance-v0"],
    "pose_align_6d_unseen_category": ENV_IDS["PoseAlign6D-UnseenCategory-v0"],
    "pose_align_planar": ENV_IDS["PoseAlignPlanar-v0"],
    "cube_planar": ENV_IDS["PoseAlignCubePlanar-v0"],
    "cube_6d": ENV_IDS["PoseAlignCube6D-v0"],
    "pose_align_all_6d": ENV_IDS["PoseAlignAll6D-v0"],
}
"""dm_control-style task names -> constructor arguments (see the Gymnasium ids)."""


class PoseAlignEnvironment(dm_env.Environment):
    """dm_env adapter: reset/step return TimeSteps; the info of the last step is in
    ``last_info``."""

    def __init__(self, env: PoseAlign6DEnv, time_limit: int = MAX_EPISODE_STEPS, seed: int | None = None):
        self._env = env
        self._time_limit = int(time_limit)
        self._seed = seed
        self._steps = 0
        self._reset_next = True
        self.last_info: dict = {}

    @property
    def task(self):
        return self._env.task

    @property
    def physics(self):
        return self._env.task.physics

    def reset(self) -> dm_env.TimeStep:
        obs, self.last_info = self._env.reset(seed=self._seed)
        self._seed = None  # later episodes continue the seeded generator
        self._steps = 0
        self._reset_next = False
        return dm_env.restart(obs)

    def step(self, action) -> dm_env.TimeStep:
        if self._reset_next:
            return self.reset()
        obs, reward, terminated, truncated, self.last_info = self._env.step(dict(action))
        self._steps += 1
        if terminated:
            self._reset_next = True
            return dm_env.termination(reward, obs)
        if truncated or self._steps >= self._time_limit:
            self._reset_next = True
            return dm_env.truncation(reward, obs)
        return dm_env.transition(reward, obs)

    def observation_spec(self):
        space = self._env.observation_space
        return {
            key: specs.BoundedArray(box.shape, np.float32, box.low, box.high, name=key)
            for key, box in space.spaces.items()
        }

    def action_spec(self):
        return {
            "location": specs.DiscreteArray(self._env.num_points, dtype=np.int64, name="location"),
            "motion": specs.BoundedArray((3,), np.float32, -1.0, 1.0, name="motion"),
        }

    def close(self):
        self._env.close()


def load(task_name: str = "pose_align_6d", task_kwargs: dict | None = None,
         environment_kwargs: dict | None = None, seed: int | None = None) -> PoseAlignEnvironment:  # fmt: skip
    """Like ``dm_control.suite.load``: a task by name, with overrides.

    Args:
        task_name: one of ``TASKS``.
        task_kwargs: constructor arguments of :class:`PoseAlign6DEnv` overriding the task's.
        environment_kwargs: {"time_limit": steps per episode (default 10)}.
        seed: seed of the first reset (later episodes continue its generator).
    """
    if task_name not in TASKS:
        raise ValueError(f"task_name: unknown {task_name!r}; valid: {sorted(TASKS)}")
    env = PoseAlign6DEnv(**{**TASKS[task_name], **(task_kwargs or {})})
    return PoseAlignEnvironment(env, seed=seed, **(environment_kwargs or {}))
