"""The pose-alignment task: "what is the problem" — episodes, goals, observations, reward,
termination and errors.

:class:`PoseAlignTask` is the one implementation of the benchmark. It owns every random
choice of an episode (object, scale, friction, initial pose, goal) and draws them all from
the generator it is handed, so that the same seed, options and actions give the same
episode bit for bit. It validates actions and reset options, runs the poke, and decides
reward, termination and truncation (a diverged simulation ends the episode and says so).
The Gymnasium environment (:mod:`nonprehensile_gym.env`) and the dm_env environment
(:mod:`nonprehensile_gym.suite`) are thin adapters of it; the time limit is theirs.
"""

from __future__ import annotations

import copy
import dataclasses
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np
from dm_control.mujoco import wrapper as dm_wrapper

from nonprehensile_gym.arena import BIN_CENTER, BIN_SIZE
from nonprehensile_gym.config import GOALS, TaskConfig
from nonprehensile_gym.constants import TIMESTEP
from nonprehensile_gym.geometry import (
    pose_matrix,
    quat_multiply,
    random_quaternions,
    rotation_angle,
    yaw_quaternion,
)
from nonprehensile_gym.objects import load_object_set
from nonprehensile_gym.observation import (
    CROP_HIGH,
    CROP_LOW,
    DepthCameras,
    DepthNoise,
    ObservationError,
    resample,
)
from nonprehensile_gym.physics import PoseAlignPhysics
from nonprehensile_gym.primitive import FrameHook, PokeResult, poke, settle
from nonprehensile_gym.reward import (
    corresponding_point_distance,
    goal_flow,
    is_success,
    observed_flow_distance,
    reward,
)
from nonprehensile_gym.scene import compiled_model

WALL_MARGIN = 0.03
"""Initial and goal positions keep the object's bounding sphere this far from the walls, m
(inside HACMan's margins, so that every goal is reachable by pushing)."""

DROP_CLEARANCE = 0.005
"""A random initial pose starts with the bounding sphere this far above the floor, m."""

GOAL_REST_TIME = 1.0
"""A sampled goal pose is simulated this long (s) to check it is at rest. 0.2 s let a bottle
lying on its side pass while it had begun to roll (4 deg in 1 s under the implicit
integrator, which damps a slow roll less than Euler did)."""

GOAL_REST_TOLERANCE = (2e-3, np.deg2rad(2.0))
"""A goal that moves more than this (m, rad) in ``GOAL_REST_TIME`` is replaced by where
it settles."""

GOAL_REST_ROUNDS = 3
"""A goal that moved is settled and checked again, at most this many times (a rocking object
can come to a stop mid-swing)."""

MAX_GOAL_TRIES = 20
"""Goals are re-drawn (up to this many times) while the episode would start solved."""

MAX_RESET_TRIES = 10
"""A drop that breaks the simulation is vanishingly rare; the reset draws the next episode
from the same generator, at most this many times."""

PHYSICS_CACHE = 32
"""Scenes (object, scale) each task keeps compiled."""

FLOW_BOUND = 2.0
"""|goal_flow| components are bounded by the bin's diagonal; 2 m is safely above, m."""

RESET_OPTIONS = ("object", "scale", "goal", "initial_pose")
"""Keys ``reset(options=...)`` accepts; each replaces one random draw of the episode."""

OPTION_SCALE_RANGE = (0.5, 1.5)
"""A scale given in ``reset(options)`` must lie in this range: objects 5-15 cm long fit the
bin, the cameras' crop and the primitive's reach."""

POSE_HEIGHT_RANGE = (0.0, 0.5)
"""A pose given in ``reset(options)`` must have its centre this high above the floor, m."""

ACTION_TOLERANCE = 1e-6
"""``motion`` components up to 1 + this are accepted (float rounding) and clipped to 1."""


@dataclass
class Episode:
    """The state of the current episode that is not in the physics."""

    name: str
    category: str
    split: str
    scale: float
    goal_position: np.ndarray  # (3,) m
    goal_quaternion: np.ndarray  # (4,) (w, x, y, z)
    surface_points: np.ndarray  # (S, 3) object frame at this scale, m
    reset_steps: int = 0
    object_normals: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # of the last observation
    object_points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    object_flow: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


@dataclass
class Transition:
    """What one step of the task returns (Gymnasium's five values)."""

    observation: dict[str, np.ndarray]
    reward: float
    terminated: bool  # success (never together with a physics error)
    truncated: bool  # a diverged simulation (the time limit is the adapter's)
    info: dict[str, Any]


class PoseAlignTask:
    """Episodes of 6D (or planar) pose alignment with the poke primitive.

    Args:
        config: the task's options (see :class:`~nonprehensile_gym.config.TaskConfig`).
    """

    def __init__(self, config: TaskConfig = TaskConfig()):
        if not isinstance(config, TaskConfig):
            raise ValueError(f"config: must be a TaskConfig, got {type(config).__name__}")
        self.config = config
        self.objects = load_object_set(config.object_set)
        names = self.objects.names(config.split)
        if config.objects is not None:
            unknown = [n for n in config.objects if n not in names]
            if unknown or not config.objects:
                raise ValueError(f"objects: {unknown or 'empty list'} not in split {config.split!r} of "
                                 f"{self.objects.name}; valid: {names}")  # fmt: skip
            names = list(config.objects)
        self.names = names
        self.num_points = config.num_points
        self.depth_noise = config.depth_noise or DepthNoise()
        self._scenes: OrderedDict[tuple[str, float], tuple[PoseAlignPhysics, DepthCameras]] = OrderedDict()
        self.physics: PoseAlignPhysics | None = None
        self.cameras: DepthCameras | None = None
        self.episode: Episode | None = None

    def observation_bounds(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """(low, high) float32 arrays of each observation key, of the key's shape."""
        n = self.num_points
        bounds = {
            "points": (np.tile(CROP_LOW, (2 * n, 1)), np.tile(CROP_HIGH, (2 * n, 1))),
            "mask": (np.zeros(2 * n), np.ones(2 * n)),
            "goal_flow": (np.full((2 * n, 3), -FLOW_BOUND), np.full((2 * n, 3), FLOW_BOUND)),
        }
        if self.config.include_normals:
            bounds["normals"] = (np.full((2 * n, 3), -1.0), np.full((2 * n, 3), 1.0))
        return {k: (low.astype(np.float32), high.astype(np.float32)) for k, (low, high) in bounds.items()}

    # ------------------------------------------------------------------ scenes
    def _scene(self, name: str, scale: float) -> tuple[PoseAlignPhysics, DepthCameras]:
        key = (name, scale)
        if key in self._scenes:
            self._scenes.move_to_end(key)
        else:
            model = compiled_model(self.objects, name, scale, self.config.physics_params)
            physics = PoseAlignPhysics.from_model(dm_wrapper.MjModel(model))
            self._scenes[key] = (physics, DepthCameras(model, self.config.camera_resolution))
            while len(self._scenes) > PHYSICS_CACHE:
                self._scenes.popitem(last=False)
        return self._scenes[key]

    # ------------------------------------------------------------------ episodes
    def reset(self, rng: np.random.Generator, options: dict | None = None) -> tuple[dict, dict]:
        """Start an episode (see the environment's "Starting State").

        Args:
            rng: the generator of every random choice.
            options: any subset of ``RESET_OPTIONS``: ``object`` (a name of the configured
                objects), ``scale`` (float in ``OPTION_SCALE_RANGE``), ``goal`` ("6d",
                "planar" or a (7,) pose: position m, quaternion w x y z, used exactly as
                given), ``initial_pose`` ((7,) pose, placed and settled like a drop).
                The random draws they replace are still made, so the rest of the episode
                is the one the same seed gives without the option; an explicit goal pose
                skips the goal's draws instead, so the draws after it differ.
        Returns:
            (observation, info).
        Raises:
            ValueError: an unknown key or a bad value, naming it and what is allowed.
        """
        choices = self._parse_options(options)
        for _ in range(MAX_RESET_TRIES):
            error = self._initialize_episode(rng, choices)
            obs, info = self._observe(rng, error)
            if "physics_error" not in info:
                break
        else:
            raise RuntimeError(f"reset: {MAX_RESET_TRIES} drops in a row diverged; last: {info['physics_error']}")
        steps = self.episode.reset_steps
        info.update(poke_valid=True, poke_invalid_reason="", poke_stuck=False, physics_steps=steps, settle_steps=steps)
        return obs, info

    def _parse_options(self, options: dict | None) -> dict:
        if options is None:
            return {}
        if not isinstance(options, dict):
            raise ValueError(f"options: must be a dict with keys among {list(RESET_OPTIONS)}, got "
                             f"{type(options).__name__}")  # fmt: skip
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise ValueError(f"options: unknown key(s) {unknown}; valid: {list(RESET_OPTIONS)}")
        out = dict(options)
        if "object" in out and out["object"] not in self.names:
            raise ValueError(f"options['object']: {out['object']!r} is not one of this environment's objects; "
                             f"valid: {self.names}")  # fmt: skip
        if "scale" in out:
            low, high = OPTION_SCALE_RANGE
            try:
                scale = float(out["scale"])
            except (TypeError, ValueError):
                scale = float("nan")
            if not low <= scale <= high:
                raise ValueError(f"options['scale']: must be a number in [{low}, {high}], got {out['scale']!r}")
            out["scale"] = scale
        if "goal" in out and not (isinstance(out["goal"], str) and out["goal"] in GOALS):
            if isinstance(out["goal"], str):
                raise ValueError(f"options['goal']: unknown {out['goal']!r}; valid: {list(GOALS)} or a (7,) pose")
            out["goal"] = _check_pose("goal", out["goal"])
        if "initial_pose" in out:
            out["initial_pose"] = _check_pose("initial_pose", out["initial_pose"])
        return out

    def _initialize_episode(self, rng: np.random.Generator, choices: dict) -> str | None:
        """Choose object and scale, drop it, draw a goal. Returns None, or a divergence
        message if the drop broke the simulation."""
        config = self.config
        # every draw is made whatever the options say, so options only replace what they name
        name = self.names[int(rng.integers(len(self.names)))]
        scale = config.scales[int(rng.integers(len(config.scales)))]
        friction_scale = float(rng.uniform(*config.friction_scale_range))
        name, scale = choices.get("object", name), choices.get("scale", scale)
        self.physics, self.cameras = self._scene(name, scale)
        physics = self.physics
        physics.reset_state()
        sliding, torsional, rolling = config.friction
        physics.set_bin_and_object_friction((sliding * friction_scale, torsional, rolling))
        physics.park_gripper()
        asset = self.objects[name]
        radius = scale * float(np.max(np.linalg.norm(asset.surface_points, axis=1)))
        self.episode = Episode(name, asset.category, asset.split, scale, np.zeros(3), np.array([1.0, 0, 0, 0]),
                               asset.surface_points.astype(np.float64) * scale)  # fmt: skip

        # initial pose: a random orientation dropped onto the floor at a random x, y
        quat = random_quaternions(rng, 1)[0]
        position = np.array([*self._random_xy(rng, radius), BIN_CENTER[2] + radius + DROP_CLEARANCE])
        if "initial_pose" in choices:
            position, quat = choices["initial_pose"][:3], choices["initial_pose"][3:]
        physics.set_object_pose(position, quat)
        steps, error = settle(physics, config.poke_params)
        self.episode.reset_steps = steps
        if error is not None:
            return error
        goal_mode = choices.get("goal", config.goal)
        if isinstance(goal_mode, np.ndarray):
            goal = (goal_mode[:3].copy(), goal_mode[3:].copy())
        else:
            current = physics.object_pose_matrix()
            for _ in range(MAX_GOAL_TRIES):  # a goal the episode would start at is no task
                if goal_mode == "6d":
                    goal = self._sample_6d_goal(rng, asset, scale, radius)
                else:
                    goal = self._sample_planar_goal(rng, radius)
                distance = corresponding_point_distance(self.episode.surface_points, current, pose_matrix(*goal))
                if not is_success(distance, config.success_distance):
                    break
        self.episode.goal_position, self.episode.goal_quaternion = goal
        physics.set_ghost_pose(*goal)
        physics.forward()
        return None

    def _random_xy(self, rng: np.random.Generator, radius: float) -> np.ndarray:
        half = np.maximum(BIN_SIZE / 2 - radius - WALL_MARGIN, 0.0)
        return BIN_CENTER[:2] + rng.uniform(-half, half)

    def _sample_6d_goal(self, rng, asset, scale: float, radius: float):
        """A stored stable pose (by its probability) with random yaw and x, y, at rest."""
        poses = asset.stable_poses
        weights = np.array([p.probability for p in poses])
        pose = poses[int(rng.choice(len(poses), p=weights / weights.sum()))]
        quat = quat_multiply(yaw_quaternion(rng.uniform(-np.pi, np.pi)), pose.quat)
        position = np.array([*self._random_xy(rng, radius), BIN_CENTER[2] + scale * pose.height])
        return self._rested(position, quat)

    def _sample_planar_goal(self, rng, radius: float):
        """The current orientation at a new x, y, at rest."""
        physics = self.physics
        quat, z = physics.object_quaternion(), physics.object_position()[2]
        return self._rested(np.array([*self._random_xy(rng, radius), z]), quat)

    def _rested(self, position, quat):
        """Simulate the object alone at the goal pose for ``GOAL_REST_TIME``; if it moves,
        the goal is where it has come to rest, checked the same way again (``GOAL_REST_ROUNDS``).
        The physics state is restored afterwards."""
        physics = self.physics
        saved = physics.save_state()
        for _ in range(GOAL_REST_ROUNDS):
            physics.set_object_pose(position, quat)
            physics.simulate(round(GOAL_REST_TIME / TIMESTEP))
            moved = np.linalg.norm(physics.object_position() - position)
            if moved <= GOAL_REST_TOLERANCE[0] and rotation_angle(physics.object_quaternion(), quat) <= GOAL_REST_TOLERANCE[1]:
                break
            settle(physics, self.config.poke_params)
            position, quat = physics.object_position(), physics.object_quaternion()
        physics.restore_state(saved)
        return np.asarray(position, dtype=np.float64), np.asarray(quat, dtype=np.float64)

    # ------------------------------------------------------------------ snapshots
    def snapshot(self) -> dict[str, Any]:
        """The whole state of the current episode: the scene (object and scale), a copy of its
        whole ``mjData`` (not only the integration state: the derived quantities the last step
        left, contacts and positions computed before its last integration, are what the next step
        starts from, and a state restored with ``mj_forward`` would differ from them in the last
        bits), the model values an episode randomises (the geoms' friction) and the episode record
        (goal, last observed points). Picklable. ``restore`` of it, in this task or in a new one
        built with the same config, continues bit for bit; the random generator is the caller's
        (the environment snapshots its own)."""
        if self.episode is None:
            return {"episode": None}
        return {
            "scene": (self.episode.name, self.episode.scale),
            "data": copy.copy(self.physics.raw_data),  # MjData's copy is a deep one
            "geom_friction": self.physics.raw_model.geom_friction.copy(),
            "episode": dataclasses.asdict(self.episode),
        }

    def restore(self, snapshot: dict[str, Any]) -> None:
        """Return to a ``snapshot()`` of a task with this config (its scene is built if needed)."""
        if snapshot.get("episode") is None:
            self.physics = self.cameras = self.episode = None
            return
        name, scale = snapshot["scene"]
        if name not in self.names:
            raise ValueError(f"snapshot: object {name!r} is not one of this task's objects; valid: {self.names}")
        self.physics, self.cameras = self._scene(name, float(scale))
        model = self.physics.raw_model
        if np.shape(snapshot["geom_friction"]) != model.geom_friction.shape:
            raise ValueError("snapshot: geom_friction of another model (was it taken with another config?)")
        model.geom_friction[:] = snapshot["geom_friction"]
        mujoco.mj_copyData(self.physics.raw_data, model, snapshot["data"])
        self.episode = Episode(**{k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in snapshot["episode"].items()})

    # ------------------------------------------------------------------ acting
    def step(self, action, rng: np.random.Generator, frame_hook: FrameHook | None = None) -> Transition:
        """Validate ``action``, poke, observe; reward, termination and truncation.

        A diverged simulation ends the episode: ``truncated=True``, ``info["physics_error"]``
        says why, and the observation is a placeholder of the right shapes (see
        :meth:`placeholder_observation`): such a transition carries no information and
        must not be learned from.
        """
        location, motion = self.validate_action(action)
        result = self.poke(location, motion, frame_hook)
        obs, info = self._observe(rng, result.error)
        info.update(poke_valid=result.valid, poke_invalid_reason=result.reason, poke_stuck=result.stuck,
                    physics_steps=result.steps, settle_steps=result.settle_steps)  # fmt: skip
        failed = "physics_error" in info
        return Transition(obs, reward(info["distance"]), bool(info["is_success"]) and not failed, failed, info)

    def poke(self, location: int, motion: np.ndarray, frame_hook: FrameHook | None = None) -> PokeResult:
        """Poke at object point ``location`` of the last observation with ``motion`` (no
        validation, no observation: the planner's and the step's common core)."""
        episode = self.episode
        return poke(self.physics, episode.object_points[location], episode.object_normals[location], motion,
                    self.config.poke_params, frame_hook=frame_hook)  # fmt: skip

    def validate_action(self, action) -> tuple[int, np.ndarray]:
        """(location, motion float64 (3,)) of a well-formed action; otherwise a ValueError
        naming the field. ``motion`` may be any real numeric array-like of shape (3,): it
        is cast to float32 (the action space's dtype), then checked finite and in [-1, 1]."""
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
        try:
            motion = np.asarray(action["motion"])
        except (TypeError, ValueError):
            motion = np.asarray(None)
        real = np.issubdtype(motion.dtype, np.integer) or np.issubdtype(motion.dtype, np.floating)
        if motion.shape != (3,) or not real:
            raise ValueError(f"action['motion']: must be a real numeric array of shape (3,), got shape "
                             f"{motion.shape} dtype {motion.dtype}")  # fmt: skip
        motion = motion.astype(np.float32)
        if not np.all(np.isfinite(motion)):
            raise ValueError(f"action['motion']: must be finite, got {motion.tolist()}")
        if np.any(np.abs(motion) > 1.0 + ACTION_TOLERANCE):
            raise ValueError(f"action['motion']: must be in [-1, 1], got {motion.tolist()}")
        return int(location), np.clip(motion.astype(np.float64), -1.0, 1.0)

    # ------------------------------------------------------------------ observation and reward
    def _observe(self, rng: np.random.Generator, error: str | None) -> tuple[dict, dict]:
        """Observation and info; a diverged simulation or an invisible object yields the
        placeholder observation and ``info["physics_error"]``."""
        info: dict[str, Any] = {}
        obs = None
        if error is None:
            try:
                obs = self.get_observation(rng)
            except ObservationError as e:
                error = str(e)
        if error is not None:
            obs = self.placeholder_observation()
            info["physics_error"] = error
        info.update(self.info())
        if error is not None:
            info["is_success"] = False
            info["observed_flow_distance"] = float("nan")  # nothing was observed
            if not np.isfinite(info["distance"]):
                info["distance"] = FLOW_BOUND
        return obs, info

    def placeholder_observation(self) -> dict[str, np.ndarray]:
        """The observation of a transition whose simulation diverged: every point at the
        crop's centre, zero flow (and normals). In the observation space, and meaningless."""
        n = self.num_points
        obs = {
            "points": np.tile(((CROP_LOW + CROP_HIGH) / 2).astype(np.float32), (2 * n, 1)),
            "mask": np.concatenate([np.ones(n), np.zeros(n)]).astype(np.float32),
            "goal_flow": np.zeros((2 * n, 3), np.float32),
        }
        if self.config.include_normals:
            obs["normals"] = np.zeros((2 * n, 3), np.float32)
        return obs

    def get_observation(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """The point-cloud observation (see the environment's docstring). Raises
        ObservationError if the object is not visible."""
        physics, episode = self.physics, self.episode
        cloud = self.cameras.point_cloud(physics.model.ptr, physics.data.ptr, physics.visual_geom, rng,
                                         self.depth_noise)  # fmt: skip
        if len(cloud.object_points) == 0:
            raise ObservationError("the cameras see no point of the object")
        obj_index = resample(len(cloud.object_points), self.num_points, rng)
        bg_index = resample(len(cloud.background_points), self.num_points, rng)
        obj_points = cloud.object_points[obj_index]
        episode.object_points = obj_points
        episode.object_normals = cloud.object_normals[obj_index]
        flow = goal_flow(obj_points, physics.object_pose_matrix(), self.goal_pose_matrix())
        episode.object_flow = flow
        n = self.num_points
        obs = {
            "points": np.concatenate([obj_points, cloud.background_points[bg_index]]).astype(np.float32),
            "mask": np.concatenate([np.ones(n), np.zeros(n)]).astype(np.float32),
            "goal_flow": np.concatenate([flow, np.zeros((n, 3))]).astype(np.float32),
        }
        if self.config.include_normals:
            obs["normals"] = np.concatenate([episode.object_normals, np.zeros((n, 3))]).astype(np.float32)
        return obs

    def goal_pose_matrix(self) -> np.ndarray:
        return pose_matrix(self.episode.goal_position, self.episode.goal_quaternion)

    def distance(self) -> float:
        """Mean corresponding-point distance between object and goal, m."""
        return corresponding_point_distance(self.episode.surface_points, self.physics.object_pose_matrix(),
                                            self.goal_pose_matrix())  # fmt: skip

    def get_reward(self) -> float:
        return reward(self.distance())

    def info(self) -> dict:
        """Diagnostics of the current state (see the environment's docstring)."""
        physics, episode = self.physics, self.episode
        distance = self.distance()
        flow = episode.object_flow  # of the last observation, taken in this same state
        return {
            "is_success": is_success(distance, self.config.success_distance),
            "distance": distance,
            "observed_flow_distance": observed_flow_distance(flow) if len(flow) else float("nan"),
            "object": episode.name,
            "category": episode.category,
            "split": episode.split,
            "scale": episode.scale,
            "object_pose": np.concatenate([physics.object_position(), physics.object_quaternion()]),
            "goal_pose": np.concatenate([episode.goal_position, episode.goal_quaternion]),
        }


def _check_pose(key: str, value) -> np.ndarray:
    """A (7,) float64 pose (position m, unit quaternion w x y z) inside the bin, or a
    ValueError naming ``options[key]``."""
    try:
        pose = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        pose = np.zeros(0)
    if pose.shape != (7,) or not np.isfinite(pose).all() or np.linalg.norm(pose[3:]) < 1e-9:
        raise ValueError(f"options[{key!r}]: must be 'a (7,) finite pose (x, y, z m, quaternion w x y z)', "
                         f"got {value!r}")  # fmt: skip
    low_z, high_z = BIN_CENTER[2] + np.array(POSE_HEIGHT_RANGE)
    inside = np.all(np.abs(pose[:2] - BIN_CENTER[:2]) <= BIN_SIZE / 2) and low_z <= pose[2] <= high_z
    if not inside:
        raise ValueError(f"options[{key!r}]: position {pose[:3].tolist()} m is outside the bin (x, y within "
                         f"{(BIN_CENTER[:2] - BIN_SIZE / 2).tolist()}..{(BIN_CENTER[:2] + BIN_SIZE / 2).tolist()}, "
                         f"z in [{low_z}, {high_z}])")  # fmt: skip
    pose[3:] /= np.linalg.norm(pose[3:])
    return pose
