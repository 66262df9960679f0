"""The task as a ``dm_env.Environment``, for users of the dm_control / dm_env API.

    import nonprehensile_gym
    env = nonprehensile_gym.suite.load("pose_align_6d", task_kwargs={"split": "unseen_instance"}, seed=0)
    timestep = env.reset()
    timestep = env.step({"location": 0, "motion": np.zeros(3)})

A thin adapter of :class:`nonprehensile_gym.task.PoseAlignTask`, like the Gymnasium
environment: the same task options (``task_kwargs`` are :class:`TaskConfig` fields, e.g.
``success_distance``), the same random generator construction (Gymnasium's seeding), so
that with the same seed and actions both give the same episode. Episodes end with a LAST
timestep on success (discount 0), after ``time_limit`` steps or on a diverged simulation
(discount 1: truncation; ``last_info["physics_error"]`` says why, and that transition must
not be learned from).
"""

from __future__ import annotations

import dm_env
import numpy as np
from dm_env import specs
from gymnasium.utils import seeding

from nonprehensile_gym.config import TaskConfig
from nonprehensile_gym.registration import ENV_IDS, MAX_EPISODE_STEPS
from nonprehensile_gym.task import PoseAlignTask

TASKS = {
    "pose_align_6d": ENV_IDS["PoseAlign6D-v0"],
    "pose_align_6d_unseen_instance": ENV_IDS["PoseAlign6D-UnseenInstance-v0"],
    "pose_align_6d_unseen_category": ENV_IDS["PoseAlign6D-UnseenCategory-v0"],
    "pose_align_planar": ENV_IDS["PoseAlignPlanar-v0"],
    "cube_planar": ENV_IDS["PoseAlignCubePlanar-v0"],
    "cube_6d": ENV_IDS["PoseAlignCube6D-v0"],
    "pose_align_all_6d": ENV_IDS["PoseAlignAll6D-v0"],
}
"""dm_control-style task names -> task options (those of the Gymnasium ids)."""


class PoseAlignEnvironment(dm_env.Environment):
    """dm_env adapter of a task: reset/step return TimeSteps; the info of the last step is
    in ``last_info``.

    Args:
        task: the task.
        time_limit: steps per episode.
        seed: seed of the first reset (later episodes continue its generator), None for
            fresh entropy.
    """

    def __init__(self, task: PoseAlignTask, time_limit: int = MAX_EPISODE_STEPS, seed: int | None = None):
        if isinstance(time_limit, bool) or not (isinstance(time_limit, (int, np.integer)) and time_limit >= 1):
            raise ValueError(f"time_limit: must be an integer >= 1 (steps), got {time_limit!r}")
        self.task = task
        self._time_limit = int(time_limit)
        self._rng, _ = seeding.np_random(seed)
        self._steps = 0
        self._reset_next = True
        self.last_info: dict = {}

    @property
    def physics(self):
        return self.task.physics

    def reset(self, options: dict | None = None) -> dm_env.TimeStep:
        """Start an episode; ``options`` as the Gymnasium environment's ``reset``."""
        obs, self.last_info = self.task.reset(self._rng, options)
        self._steps = 0
        self._reset_next = False
        return dm_env.restart(obs)

    def step(self, action) -> dm_env.TimeStep:
        if self._reset_next:
            return self.reset()
        t = self.task.step(dict(action), self._rng)
        self.last_info = t.info
        self._steps += 1
        if t.terminated:
            self._reset_next = True
            return dm_env.termination(t.reward, t.observation)
        if t.truncated or self._steps >= self._time_limit:
            self._reset_next = True
            return dm_env.truncation(t.reward, t.observation)
        return dm_env.transition(t.reward, t.observation)

    def observation_spec(self):
        return {
            key: specs.BoundedArray(low.shape, np.float32, low, high, name=key)
            for key, (low, high) in self.task.observation_bounds().items()
        }

    def action_spec(self):
        return {
            "location": specs.DiscreteArray(self.task.num_points, dtype=np.int64, name="location"),
            "motion": specs.BoundedArray((3,), np.float32, -1.0, 1.0, name="motion"),
        }


def load(task_name: str = "pose_align_6d", task_kwargs: dict | None = None,
         environment_kwargs: dict | None = None, seed: int | None = None) -> PoseAlignEnvironment:  # fmt: skip
    """Like ``dm_control.suite.load``: a task by name, with overrides.

    Args:
        task_name: one of ``TASKS``.
        task_kwargs: :class:`TaskConfig` fields overriding the task's (e.g.
            ``{"success_distance": 0.02, "object_set": "housekeep44"}``).
        environment_kwargs: ``{"time_limit": steps per episode}`` (default 10).
        seed: seed of the first reset (later episodes continue its generator).
    """
    if task_name not in TASKS:
        raise ValueError(f"task_name: unknown {task_name!r}; valid: {sorted(TASKS)}")
    environment_kwargs = dict(environment_kwargs or {})
    unknown = sorted(set(environment_kwargs) - {"time_limit"})
    if unknown:
        raise ValueError(f"environment_kwargs: unknown key(s) {unknown}; valid: ['time_limit']")
    config = TaskConfig.from_kwargs(**{**TASKS[task_name], **(task_kwargs or {})})
    return PoseAlignEnvironment(PoseAlignTask(config), seed=seed, **environment_kwargs)
