"""The task's options, in one frozen dataclass: the single source of truth.

:class:`TaskConfig` is what :class:`nonprehensile_gym.task.PoseAlignTask` is built from;
the Gymnasium environment (``PoseAlign6DEnv(**fields)`` or ``PoseAlign6DEnv(config=...)``)
and the dm_env suite (``suite.load(task_kwargs=fields)``) only forward it. Every field is
documented, with its default, in the "Arguments" table of ``PoseAlign6DEnv``'s docstring (a
test checks that the table lists exactly these fields and defaults).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from nonprehensile_gym.constants import FRICTION, OBJECT_DENSITY, SCALE_FACTORS
from nonprehensile_gym.objects import ObjectSet
from nonprehensile_gym.objects.library import check_split
from nonprehensile_gym.observation import DepthNoise
from nonprehensile_gym.primitive import PokeParams
from nonprehensile_gym.reward import SUCCESS_DISTANCE
from nonprehensile_gym.scene import PhysicsParams

GOALS = ("6d", "planar")
"""Goal modes: a stable resting pose (6D) or the current orientation at a new place."""

MIN_CAMERA_PIXELS = 8
"""Smallest camera side accepted, px."""


@dataclass(frozen=True)
class TaskConfig:
    """Options of the pose-alignment task (see ``PoseAlign6DEnv``'s Arguments table).

    Values are normalised on construction (an int camera resolution becomes (h, w), a
    depth-noise dict a :class:`DepthNoise`, lists tuples of floats), and every bad value
    raises a ``ValueError`` naming the field and what is allowed.
    """

    object_set: str | Path | ObjectSet = "procedural44"  # set name or folder
    split: str = "train"  # train | unseen_instance | unseen_category | all
    objects: tuple[str, ...] | None = None  # restrict to these names of the split
    goal: str = "6d"  # 6d | planar
    num_points: int = 400  # object points, and background points, per observation
    camera_resolution: tuple[int, int] = (128, 128)  # (height, width) px of each depth camera
    depth_noise: DepthNoise | None = None  # None: exact depth
    include_normals: bool = False  # add obs["normals"] (2N, 3)
    success_distance: float = SUCCESS_DISTANCE  # m, mean corresponding-point distance
    density: float = OBJECT_DENSITY  # kg/m^3
    friction: tuple[float, float, float] = FRICTION  # object and bin: sliding, torsional, rolling
    friction_scale_range: tuple[float, float] = (1.0, 1.0)  # per-episode factor on sliding friction
    scales: tuple[float, ...] = SCALE_FACTORS  # per-episode object scale factors
    poke_params: PokeParams = PokeParams()  # the primitive's distances, durations, thresholds

    def __post_init__(self):
        set_ = object.__setattr__  # frozen: normalise in place once, here
        check_split(self.split)
        if self.objects is not None:
            if isinstance(self.objects, str) or not all(isinstance(n, str) for n in self.objects):
                raise ValueError(f"objects: must be a list of object names, got {self.objects!r}")
            set_(self, "objects", tuple(self.objects))
        if self.goal not in GOALS:
            raise ValueError(f"goal: unknown {self.goal!r}; valid: {list(GOALS)}")
        if isinstance(self.num_points, bool) or not (isinstance(self.num_points, int) and self.num_points >= 1):
            raise ValueError(f"num_points: must be an integer >= 1, got {self.num_points!r}")
        resolution = self.camera_resolution
        if isinstance(resolution, int) and not isinstance(resolution, bool):
            resolution = (resolution, resolution)
        try:
            resolution = tuple(int(v) for v in resolution)
        except TypeError:
            resolution = ()
        if len(resolution) != 2 or min(resolution) < MIN_CAMERA_PIXELS:
            raise ValueError(f"camera_resolution: must be (height, width) >= {MIN_CAMERA_PIXELS} px or one int, "
                             f"got {self.camera_resolution!r}")  # fmt: skip
        set_(self, "camera_resolution", resolution)
        if isinstance(self.depth_noise, dict):
            set_(self, "depth_noise", DepthNoise(**self.depth_noise))
        elif self.depth_noise is not None and not isinstance(self.depth_noise, DepthNoise):
            raise ValueError(f"depth_noise: must be None, a DepthNoise or a dict of its fields, got {self.depth_noise!r}")
        if not isinstance(self.include_normals, bool):
            raise ValueError(f"include_normals: must be True or False, got {self.include_normals!r}")
        if not _positive(self.success_distance):
            raise ValueError(f"success_distance: must be a positive finite distance (m), got {self.success_distance!r}")
        set_(self, "success_distance", float(self.success_distance))
        set_(self, "density", float(self.density) if _positive(self.density) else self.density)
        set_(self, "friction", tuple(float(f) for f in self.friction))
        PhysicsParams(density=self.density, friction=self.friction)  # validates both
        low, high = self.friction_scale_range
        if not (0 < low <= high < math.inf):
            raise ValueError(f"friction_scale_range: must be 0 < low <= high, got {self.friction_scale_range!r}")
        set_(self, "friction_scale_range", (float(low), float(high)))
        if not self.scales or not all(_positive(s) for s in self.scales):
            raise ValueError(f"scales: must be a non-empty list of positive factors, got {self.scales!r}")
        set_(self, "scales", tuple(float(s) for s in self.scales))
        if not isinstance(self.poke_params, PokeParams):
            raise ValueError(f"poke_params: must be a PokeParams, got {type(self.poke_params).__name__}")

    @classmethod
    def fields(cls) -> tuple[str, ...]:
        """The option names, in order."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_kwargs(cls, config: TaskConfig | None = None, **overrides: Any) -> TaskConfig:
        """``config`` (or the defaults) with ``overrides`` replaced; unknown names raise a
        ``ValueError`` that lists the valid ones."""
        unknown = sorted(set(overrides) - set(cls.fields()))
        if unknown:
            raise ValueError(f"unknown task option(s) {unknown}; valid: {list(cls.fields())}")
        if config is None:
            return cls(**overrides)
        if not isinstance(config, cls):
            raise ValueError(f"config: must be a TaskConfig, got {type(config).__name__}")
        return dataclasses.replace(config, **overrides)

    @property
    def physics_params(self) -> PhysicsParams:
        """The part of the options compiled into the scene model."""
        return PhysicsParams(density=self.density, friction=self.friction)


def _positive(value) -> bool:
    try:
        return bool(0 < float(value) < math.inf)
    except (TypeError, ValueError):
        return False
