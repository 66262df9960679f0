"""The Gymnasium environment ``PoseAlign6D-v0`` (and its variants)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from nonprehensile_gym.constants import FRICTION, OBJECT_DENSITY, SCALE_FACTORS
from nonprehensile_gym.objects import ObjectSet
from nonprehensile_gym.observation import CROP_HIGH, CROP_LOW, DepthNoise, ObservationError
from nonprehensile_gym.primitive import PokeParams
from nonprehensile_gym.reward import reward as distance_reward
from nonprehensile_gym.scene import PhysicsParams
from nonprehensile_gym.task import PoseAlignTask

MAX_RESET_TRIES = 10

FLOW_BOUND = 2.0
"""|goal_flow| components are bounded by the bin's diagonal; 2 m is safely above, m."""


class PoseAlign6DEnv(gym.Env):
    """Non-prehensile 6D pose alignment: push and flip an object into a goal pose.

    ## Description
    An object from a 44-object benchmark set lies in a bin (0.45 x 0.54 m floor). A goal
    pose is drawn: with ``goal="6d"`` a stable resting pose of the object with random yaw
    and position; with ``goal="planar"`` the current orientation at a new position. A
    floating two-finger gripper (fingers closed, pointing down) acts by *pokes*: the agent
    picks one point of the observed object point cloud as the contact location and gives
    the motion parameters; the gripper pushes there and the object is let settle. This is
    the task of HACMan (Zhou et al., CoRL 2023) and Diff-HySAC (Le et al., RA-L 2025), built
    on MuJoCo through dm_control with a multi-part CoACD collision model of every object.

    ## Action Space
    ``Dict(location=Discrete(num_points), motion=Box(-1, 1, (3,), float32))``

    | key      | type / shape | meaning                                                           | unit |
    |----------|--------------|-------------------------------------------------------------------|------|
    | location | int in [0, num_points) | index of the contact point among the object points (rows 0..num_points-1) of the CURRENT observation | - |
    | motion   | (3,) in [-1, 1] | push displacement per push, times 3 cm; three pushes (up to 9 cm per axis) | 3 cm |

    The poke: the fingertip is placed at p + 4 cm n (n: outward normal at the contact point p,
    from the ray-cast hit) if that is collision-free and reachable; it approaches via
    p + 2 cm n to p, pushes three times to (current fingertip + 3 cm * motion), 0.5 s each,
    retreats, lifts clear and leaves; the object settles until at rest (linear speed
    < 5 mm/s and angular speed < 0.05 rad/s for 0.1 s) or for at most 2 s. An invalid poke
    (pre-contact pose in collision or out of reach) runs no motion, counts as a step and
    sets ``info["poke_valid"] = False``. A malformed action (wrong keys, shapes or dtypes,
    non-finite or out-of-range motion, location out of range) raises ``ValueError``.

    ## Observation Space
    ``Dict(points=Box(2N, 3), mask=Box(2N,), goal_flow=Box(2N, 3))``, float32, world frame,
    N = ``num_points`` (400): rows 0..N-1 are object points, rows N..2N-1 background points.

    | key       | shape   | meaning                                                         | unit |
    |-----------|---------|-----------------------------------------------------------------|------|
    | points    | (2N, 3) | xyz of the point, cropped to the inside of the bin              | m    |
    | mask      | (2N,)   | 1 for object points, 0 for background (ground-truth segmentation) | -  |
    | goal_flow | (2N, 3) | T_goal T_obj^-1 p - p for object points, 0 for background       | m    |

    Points come from three virtual depth cameras (front (1.0, 0, 0.715) m, fovy 45 deg;
    left/right (0.2, +-0.4, 0.365) m, fovy 60 deg; all looking at the bin centre
    (0.5, 0, 0.065) m), rendered by ray casting (``mujoco.mj_multiRay``, no OpenGL), cropped
    to the bin, voxel-downsampled (object 5 mm, background 2 cm) and resampled to exactly N
    object and N background points with the environment's seeded generator (random without
    replacement, or padded by repetition).

    ## Rewards
    ``reward = -d``, where d (m) is the mean distance between corresponding points of the
    object and of the goal over the object's fixed 1024-point surface sample. No bonus, no
    scaling (as HACMan). ``info["observed_flow_distance"]`` is HACMan's variant of d, over the
    observed object points only.

    ## Starting State
    An object (uniformly from the split, or from ``objects``) at a scale factor uniformly
    from {0.8, 0.9, 1.0, 1.1, 1.2}, with random orientation and x, y, dropped onto the
    floor and settled. The goal is checked to be at rest (simulated 0.2 s; replaced by where
    it settles if it moves). A goal is re-drawn while the episode would start solved.

    ## Episode End
    - Termination: success, d < 0.03 m.
    - Truncation: 10 steps (``max_episode_steps`` of the registered ids), or a diverged
      simulation (non-finite state, a MuJoCo warning that corrupts the step, the object
      out of the bin), reported in ``info["physics_error"]``.

    ## Information
    ``is_success``, ``distance`` (m), ``observed_flow_distance`` (m), ``poke_valid``,
    ``poke_invalid_reason``, ``object``, ``category``, ``split``, ``scale``,
    ``object_pose`` and ``goal_pose`` ((7,): position m, quaternion w x y z),
    ``physics_steps`` and ``settle_steps`` (of this step; at reset, the drop's), and
    ``physics_error`` when the simulation diverged.

    ## Arguments

    | argument              | default          | description |
    |-----------------------|------------------|-------------|
    | object_set            | "procedural44"   | set name ("procedural44", "housekeep44" once imported) or a folder path |
    | split                 | "train"          | "train", "unseen_instance", "unseen_category" or "all" |
    | objects               | None             | restrict to these object names (of the split) |
    | goal                  | "6d"             | "6d" (stable pose goals) or "planar" (same orientation, new position) |
    | num_points            | 400              | object points and background points in each observation |
    | camera_resolution     | 128              | pixels (height, width) of each depth camera, or one int |
    | depth_noise           | None             | DepthNoise or dict(depth_std m, depth_std_per_m, dropout) |
    | density               | 50.0             | object density, kg/m^3 |
    | friction              | (0.5, 0.005, 0.0001) | object and bin friction (sliding, torsional, rolling) |
    | friction_scale_range  | (1.0, 1.0)       | per-episode factor on sliding friction, uniform (domain randomisation) |
    | scales                | (0.8, ..., 1.2)  | per-episode object scale factors |
    | poke_params           | PokeParams()     | the primitive's distances, durations and settle thresholds |
    | render_mode           | None             | None or "rgb_array" (MuJoCo renderer; needs EGL or OSMesa) |
    | render_size           | (480, 640)       | rendered frame (height, width), px |

    ## Version History
    - v0: initial release (object library format 1, multi-part CoACD collision, ray-cast
      observations, early settling).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(
        self,
        object_set: str | Path | ObjectSet = "procedural44",
        split: str = "train",
        objects: list[str] | tuple[str, ...] | None = None,
        goal: str = "6d",
        num_points: int = 400,
        camera_resolution: tuple[int, int] | int = 128,
        depth_noise: DepthNoise | dict | None = None,
        density: float = OBJECT_DENSITY,
        friction: tuple[float, float, float] = FRICTION,
        friction_scale_range: tuple[float, float] = (1.0, 1.0),
        scales: tuple[float, ...] = SCALE_FACTORS,
        poke_params: PokeParams | None = None,
        render_mode: str | None = None,
        render_size: tuple[int, int] = (480, 640),
    ):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode: unknown {render_mode!r}; valid: {[None, *self.metadata['render_modes']]}")
        self.task = PoseAlignTask(
            object_set=object_set, split=split, objects=objects, goal=goal, num_points=num_points,
            camera_resolution=camera_resolution, depth_noise=depth_noise,
            physics_params=PhysicsParams(density=float(density), friction=tuple(float(f) for f in friction)),
            friction_scale_range=friction_scale_range, scales=scales, poke_params=poke_params or PokeParams(),
        )  # fmt: skip
        n = self.task.num_points
        self.num_points = n
        self.render_mode = render_mode
        self.render_size = tuple(render_size)
        self.action_space = spaces.Dict(
            {"location": spaces.Discrete(n), "motion": spaces.Box(-1.0, 1.0, (3,), np.float32)}
        )
        self.observation_space = spaces.Dict(
            {
                "points": spaces.Box(np.tile(CROP_LOW, (2 * n, 1)).astype(np.float32),
                                     np.tile(CROP_HIGH, (2 * n, 1)).astype(np.float32), dtype=np.float32),
                "mask": spaces.Box(0.0, 1.0, (2 * n,), np.float32),
                "goal_flow": spaces.Box(-FLOW_BOUND, FLOW_BOUND, (2 * n, 3), np.float32),
            }
        )  # fmt: skip
        self._renderer = None
        self._needs_reset = True

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        for _ in range(MAX_RESET_TRIES):
            error = self.task.initialize_episode(self.np_random)
            obs, info = self._observe(error)
            if "physics_error" not in info:
                break
            # a broken drop is vanishingly rare: draw the next episode from the same generator
        else:
            raise RuntimeError(f"reset: {MAX_RESET_TRIES} drops in a row diverged; last: {info['physics_error']}")
        info.update(poke_valid=True, poke_invalid_reason="", physics_steps=self.task.episode.reset_steps,
                    settle_steps=self.task.episode.reset_steps)  # fmt: skip
        self._needs_reset = False
        return obs, info

    def step(self, action):
        if self._needs_reset:
            raise RuntimeError("step() called before reset() or after the episode ended; call reset()")
        location, motion = self._validate(action)
        result = self.task.poke(location, motion)
        obs, info = self._observe(result.error)
        info.update(poke_valid=result.valid, poke_invalid_reason=result.reason, physics_steps=result.steps,
                    settle_steps=result.settle_steps)  # fmt: skip
        reward = distance_reward(info["distance"])
        terminated = bool(info["is_success"]) and "physics_error" not in info
        truncated = "physics_error" in info
        self._needs_reset = terminated or truncated
        return obs, reward, terminated, truncated, info

    def _observe(self, error: str | None):
        """Observation and info; a diverged simulation or an invisible object yields the
        last good observation's shape filled with zeros and ``info["physics_error"]``."""
        info: dict[str, Any] = {}
        obs = None
        if error is None:
            try:
                obs = self.task.get_observation(self.np_random)
            except ObservationError as e:
                error = str(e)
        if error is not None:
            n = self.num_points
            obs = {
                "points": np.tile(((CROP_LOW + CROP_HIGH) / 2).astype(np.float32), (2 * n, 1)),
                "mask": np.concatenate([np.ones(n), np.zeros(n)]).astype(np.float32),
                "goal_flow": np.zeros((2 * n, 3), np.float32),
            }
            info["physics_error"] = error
        info.update(self.task.info())
        if error is not None:
            info["is_success"] = False
            info["observed_flow_distance"] = float("nan")  # nothing was observed
            if not np.isfinite(info["distance"]):
                info["distance"] = FLOW_BOUND
        return obs, info

    def _validate(self, action) -> tuple[int, np.ndarray]:
        n = self.num_points
        if not isinstance(action, dict) or set(action) != {"location", "motion"}:
            keys = sorted(action) if isinstance(action, dict) else type(action).__name__
            raise ValueError(f"action: must be a dict with keys ['location', 'motion'], got {keys}")
        location = action["location"]
        if isinstance(location, np.ndarray) and location.shape == ():
            location = location.item()
        if isinstance(location, (bool, np.bool_)) or not isinstance(location, (int, np.integer)):
            raise ValueError(f"action['location']: must be an integer in [0, {n}), got {location!r}")
        if not 0 <= int(location) < n:
            raise ValueError(f"action['location']: must be in [0, {n}), got {location}")
        motion = np.asarray(action["motion"])
        if motion.shape != (3,) or not np.issubdtype(motion.dtype, np.floating):
            raise ValueError(
                f"action['motion']: must be a float array of shape (3,), got shape {motion.shape} dtype {motion.dtype}"
            )
        if not np.all(np.isfinite(motion)):
            raise ValueError(f"action['motion']: must be finite, got {motion.tolist()}")
        if np.any(np.abs(motion) > 1.0 + 1e-6):
            raise ValueError(f"action['motion']: must be in [-1, 1], got {motion.tolist()}")
        return int(location), np.clip(motion.astype(np.float64), -1.0, 1.0)

    # ------------------------------------------------------------------ rendering
    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            from nonprehensile_gym.rendering import FrameRenderer

            self._renderer = FrameRenderer(self.render_size)
        return self._renderer.render(self.task.physics)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
