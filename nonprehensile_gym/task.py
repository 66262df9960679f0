"""The pose-alignment task: "what is the problem" — episodes, goals, observations, reward.

:class:`PoseAlignTask` owns every random choice of an episode (object, scale, friction,
initial pose, goal) and draws them all from the generator it is handed, so that the same
seed and actions give the same episode bit for bit. The Gymnasium environment
(:mod:`nonprehensile_gym.env`) and the dm_env environment (:mod:`nonprehensile_gym.suite`)
are thin adapters around it.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from dm_control.mujoco import wrapper as dm_wrapper

from nonprehensile_gym.arena import BIN_CENTER, BIN_SIZE
from nonprehensile_gym.constants import SCALE_FACTORS, TIMESTEP
from nonprehensile_gym.objects import ObjectSet, load_object_set
from nonprehensile_gym.objects.library import check_split
from nonprehensile_gym.objects.stable_poses import random_quaternions, rotation_angle
from nonprehensile_gym.observation import DepthCameras, DepthNoise, ObservationError, resample
from nonprehensile_gym.physics import PoseAlignPhysics, pose_matrix
from nonprehensile_gym.primitive import PokeParams, PokeResult, poke, settle
from nonprehensile_gym.reward import (
    corresponding_point_distance,
    goal_flow,
    is_success,
    observed_flow_distance,
    reward,
)
from nonprehensile_gym.scene import PhysicsParams, compiled_model

GOALS = ("6d", "planar")

WALL_MARGIN = 0.03
"""Initial and goal positions keep the object's bounding sphere this far from the walls, m
(inside HACMan's margins, so that every goal is reachable by pushing)."""

GOAL_REST_TIME = 0.2
"""A sampled goal pose is simulated this long (s) to check it is at rest."""

GOAL_REST_TOLERANCE = (2e-3, np.deg2rad(2.0))
"""A goal that moves more than this (m, rad) in ``GOAL_REST_TIME`` is replaced by where
it settles."""

MAX_GOAL_TRIES = 20
"""Goals are re-drawn (up to this many times) while the episode would start solved."""

PHYSICS_CACHE = 32
"""Scenes (object, scale) each environment keeps compiled."""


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


class PoseAlignTask:
    """Episodes of 6D (or planar) pose alignment with the poke primitive.

    Args: see :class:`nonprehensile_gym.env.PoseAlign6DEnv` (same names).
    """

    def __init__(
        self,
        object_set: str | Path | ObjectSet = "procedural44",
        split: str = "train",
        objects: list[str] | tuple[str, ...] | None = None,
        goal: str = "6d",
        num_points: int = 400,
        camera_resolution: tuple[int, int] | int = 128,
        depth_noise: DepthNoise | dict | None = None,
        physics_params: PhysicsParams = PhysicsParams(),
        friction_scale_range: tuple[float, float] = (1.0, 1.0),
        scales: tuple[float, ...] = SCALE_FACTORS,
        poke_params: PokeParams = PokeParams(),
    ):
        self.objects = object_set if isinstance(object_set, ObjectSet) else load_object_set(object_set)
        check_split(split)
        names = self.objects.names(split)
        if objects is not None:
            unknown = [n for n in objects if n not in names]
            if unknown or not objects:
                raise ValueError(f"objects: {unknown or 'empty list'} not in split {split!r} of "
                                 f"{self.objects.name}; valid: {names}")  # fmt: skip
            names = list(objects)
        if goal not in GOALS:
            raise ValueError(f"goal: unknown {goal!r}; valid: {list(GOALS)}")
        if not (isinstance(num_points, (int, np.integer)) and num_points >= 1):
            raise ValueError(f"num_points: must be an integer >= 1, got {num_points!r}")
        if isinstance(camera_resolution, (int, np.integer)):
            camera_resolution = (int(camera_resolution), int(camera_resolution))
        if len(camera_resolution) != 2 or min(camera_resolution) < 8:
            raise ValueError(f"camera_resolution: must be (height, width) >= 8 px, got {camera_resolution!r}")
        if isinstance(depth_noise, dict):
            depth_noise = DepthNoise(**depth_noise)
        low, high = friction_scale_range
        if not (0 < low <= high):
            raise ValueError(f"friction_scale_range: must be 0 < low <= high, got {friction_scale_range!r}")
        if not scales or any(not (s > 0) for s in scales):
            raise ValueError(f"scales: must be positive factors, got {scales!r}")
        self.names = names
        self.split = split
        self.goal = goal
        self.num_points = int(num_points)
        self.camera_resolution = tuple(int(v) for v in camera_resolution)
        self.depth_noise = depth_noise or DepthNoise()
        self.physics_params = physics_params
        self.friction_scale_range = (float(low), float(high))
        self.scales = tuple(float(s) for s in scales)
        self.poke_params = poke_params
        self._scenes: OrderedDict[tuple[str, float], tuple[PoseAlignPhysics, DepthCameras]] = OrderedDict()
        self.physics: PoseAlignPhysics | None = None
        self.cameras: DepthCameras | None = None
        self.episode: Episode | None = None

    # ------------------------------------------------------------------ scenes
    def _scene(self, name: str, scale: float) -> tuple[PoseAlignPhysics, DepthCameras]:
        key = (name, scale)
        if key in self._scenes:
            self._scenes.move_to_end(key)
        else:
            model = compiled_model(self.objects, name, scale, self.physics_params)
            physics = PoseAlignPhysics.from_model(dm_wrapper.MjModel(model))
            self._scenes[key] = (physics, DepthCameras(model, self.camera_resolution))
            while len(self._scenes) > PHYSICS_CACHE:
                self._scenes.popitem(last=False)
        return self._scenes[key]

    # ------------------------------------------------------------------ episodes
    def initialize_episode(self, rng: np.random.Generator) -> str | None:
        """Start an episode: choose object and scale, drop it, draw a goal.

        Returns:
            None, or a divergence message if the drop broke the simulation.
        """
        name = self.names[int(rng.integers(len(self.names)))]
        scale = self.scales[int(rng.integers(len(self.scales)))]
        friction_scale = float(rng.uniform(*self.friction_scale_range))
        self.physics, self.cameras = self._scene(name, scale)
        physics = self.physics
        model, data = physics.model.ptr, physics.data.ptr
        mujoco.mj_resetData(model, data)
        self._apply_friction(friction_scale)
        physics.park_gripper()
        asset = self.objects[name]
        radius = scale * float(np.max(np.linalg.norm(asset.surface_points, axis=1)))
        self.episode = Episode(name, asset.category, asset.split, scale, np.zeros(3), np.array([1.0, 0, 0, 0]),
                               asset.surface_points.astype(np.float64) * scale)  # fmt: skip

        # initial pose: a random orientation dropped onto the floor at a random x, y
        quat = random_quaternions(rng, 1)[0]
        position = np.array([*self._random_xy(rng, radius), BIN_CENTER[2] + radius + 0.005])
        physics.set_object_pose(position, quat)
        steps, error = settle(physics, self.poke_params)
        self.episode.reset_steps = steps
        if error is not None:
            return error
        current = physics.object_pose_matrix()
        for _ in range(MAX_GOAL_TRIES):  # a goal the episode would start at is no task
            if self.goal == "6d":
                goal = self._sample_6d_goal(rng, asset, scale, radius)
            else:
                goal = self._sample_planar_goal(rng, radius)
            if not is_success(corresponding_point_distance(self.episode.surface_points, current, pose_matrix(*goal))):
                break
        self.episode.goal_position, self.episode.goal_quaternion = goal
        physics.set_ghost_pose(*goal)
        mujoco.mj_forward(model, data)
        return None

    def _apply_friction(self, factor: float) -> None:
        model = self.physics.model.ptr
        sliding, torsional, rolling = self.physics_params.friction
        colliding = model.geom_contype > 0
        fingers = np.isin(np.arange(model.ngeom), self.physics._ids()["finger_geoms"])
        model.geom_friction[colliding & ~fingers] = (sliding * factor, torsional, rolling)

    def _random_xy(self, rng: np.random.Generator, radius: float) -> np.ndarray:
        half = np.maximum(BIN_SIZE / 2 - radius - WALL_MARGIN, 0.0)
        return BIN_CENTER[:2] + rng.uniform(-half, half)

    def _sample_6d_goal(self, rng, asset, scale: float, radius: float):
        """A stored stable pose (by its probability) with random yaw and x, y, at rest."""
        poses = asset.stable_poses
        weights = np.array([p.probability for p in poses])
        pose = poses[int(rng.choice(len(poses), p=weights / weights.sum()))]
        yaw = rng.uniform(-np.pi, np.pi)
        quat = np.empty(4)
        mujoco.mju_mulQuat(quat, np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]), np.asarray(pose.quat))
        position = np.array([*self._random_xy(rng, radius), BIN_CENTER[2] + scale * pose.height])
        return self._rested(position, quat)

    def _sample_planar_goal(self, rng, radius: float):
        """The current orientation at a new x, y, at rest."""
        physics = self.physics
        quat, z = physics.object_quaternion(), physics.object_position()[2]
        return self._rested(np.array([*self._random_xy(rng, radius), z]), quat)

    def _rested(self, position, quat):
        """Simulate the object alone at the goal pose for ``GOAL_REST_TIME``; if it moves,
        the goal is where it has come to rest. The physics state is restored afterwards."""
        physics = self.physics
        model, data = physics.model.ptr, physics.data.ptr
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        saved = np.empty(mujoco.mj_stateSize(model, spec))
        mujoco.mj_getState(model, data, saved, spec)
        physics.set_object_pose(position, quat)
        mujoco.mj_step(model, data, nstep=round(GOAL_REST_TIME / TIMESTEP))
        moved = np.linalg.norm(physics.object_position() - position)
        if moved > GOAL_REST_TOLERANCE[0] or rotation_angle(physics.object_quaternion(), quat) > GOAL_REST_TOLERANCE[1]:
            settle(physics, self.poke_params)
            position, quat = physics.object_position(), physics.object_quaternion()
        mujoco.mj_setState(model, data, saved, spec)
        mujoco.mj_forward(model, data)
        return np.asarray(position, dtype=np.float64), np.asarray(quat, dtype=np.float64)

    # ------------------------------------------------------------------ observation and reward
    def get_observation(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """The point-cloud observation (see the environment's docstring). Raises
        ObservationError if the object is not visible."""
        physics, episode = self.physics, self.episode
        cloud = self.cameras.point_cloud(physics.model.ptr, physics.data.ptr, physics._ids()["visual_geom"], rng,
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
        return {
            "points": np.concatenate([obj_points, cloud.background_points[bg_index]]).astype(np.float32),
            "mask": np.concatenate([np.ones(n), np.zeros(n)]).astype(np.float32),
            "goal_flow": np.concatenate([flow, np.zeros((n, 3))]).astype(np.float32),
        }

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
            "is_success": is_success(distance),
            "distance": distance,
            "observed_flow_distance": observed_flow_distance(flow) if len(flow) else float("nan"),
            "object": episode.name,
            "category": episode.category,
            "split": episode.split,
            "scale": episode.scale,
            "object_pose": np.concatenate([physics.object_position(), physics.object_quaternion()]),
            "goal_pose": np.concatenate([episode.goal_position, episode.goal_quaternion]),
        }

    # ------------------------------------------------------------------ acting
    def poke(self, location: int, motion: np.ndarray) -> PokeResult:
        """Poke at object point ``location`` of the last observation with ``motion``."""
        episode = self.episode
        return poke(self.physics, episode.object_points[location], episode.object_normals[location], motion,
                    self.poke_params)  # fmt: skip
