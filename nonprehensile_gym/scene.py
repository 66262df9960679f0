"""The scene: bin arena + gripper + one object (+ its goal ghost), built with PyMJCF.

MuJoCo bakes mesh scale into the compiled model, so a scene is compiled once per
(object, scale, physics parameters) and cached per process; everything else (object and
goal poses, gripper state, friction) is re-randomised in place on the compiled model.
"""

from __future__ import annotations

import copy
import functools
from dataclasses import dataclass

import mujoco
from dm_control import mjcf

from nonprehensile_gym.arena import ARENA_GROUP, bin_arena
from nonprehensile_gym.constants import FRICTION, OBJECT_DENSITY
from nonprehensile_gym.gripper import GRIPPER_GROUP, HOME, gripper
from nonprehensile_gym.objects import ObjectAsset, ObjectSet, load_object_set
from nonprehensile_gym.objects.mjcf import VISUAL_GEOM, VISUAL_GROUP, object_fragment

OBJECT_MODEL = "object"
"""Namescope of the object fragment in the scene: its elements are ``object/<name>``."""

OBJECT_FREE_JOINT = "free"
"""Name of the object's free joint, added to its attachment frame."""

GRIPPER_MODEL = "gripper"
"""Namescope of the gripper in the scene: its elements are ``gripper/<name>``."""

GHOST_BODY = "goal_ghost"
"""Name of the mocap body (and geom) drawing the goal pose."""

GHOST_GROUP = 5
"""Geom group of the goal ghost: drawn in renders, never ray-cast, never colliding."""

CACHE_SIZE = 256
"""Compiled scene models kept per process (about 1-3 MB each; 44 objects x 5 scales fit)."""


@dataclass(frozen=True)
class PhysicsParams:
    """Physical parameters of a scene (part of the compiled-model cache key)."""

    density: float = OBJECT_DENSITY  # kg/m^3
    friction: tuple[float, float, float] = FRICTION  # object and bin: sliding, torsional, rolling

    def __post_init__(self):
        if not (self.density > 0 and float(self.density) < float("inf")):
            raise ValueError(f"density: must be a positive finite number (kg/m^3), got {self.density!r}")
        if len(self.friction) != 3 or not all(f >= 0 for f in self.friction):
            raise ValueError(f"friction: must be 3 non-negative numbers (sliding, torsional, rolling), got {self.friction!r}")


def scoped(scope: str, name: str) -> str:
    """The full name of element ``name`` of an attached model ``scope`` in the scene."""
    return f"{scope}/{name}"


OBJECT_JOINT = scoped(OBJECT_MODEL, OBJECT_FREE_JOINT) + "/"
"""Full name of the object's free joint (dm_control names a joint of an attachment frame
with a trailing "/")."""


def scene_model(asset: ObjectAsset, scale: float, params: PhysicsParams = PhysicsParams()) -> mjcf.RootElement:
    """The MJCF model of one episode's scene.

    Named elements (after attachment; the constants of this module, of ``gripper`` and of
    ``objects.mjcf``, joined by :func:`scoped`): the object's free joint ``object/free/``,
    its body ``object/object``, visual geom ``object/visual`` and parts ``object/part_###``;
    the gripper's joints ``gripper/slide_{x,y,z}``, ``gripper/hinge_{x,y,z}`` and actuators
    of the same names, its fingers ``gripper/finger_{left,right}``; the mocap body
    ``goal_ghost``.
    """
    root = bin_arena(friction=params.friction)
    hand = gripper()
    hand.model = GRIPPER_MODEL
    hand_frame = root.attach(hand)
    hand_frame.pos = (0.0, 0.0, 0.0)  # slide joint positions are world coordinates
    obj = object_fragment(asset, scale=scale, density=params.density, friction=params.friction,
                          model_name=OBJECT_MODEL)  # fmt: skip
    frame = root.attach(obj)
    frame.add("freejoint", name=OBJECT_FREE_JOINT)
    frame.pos = HOME  # replaced at every reset
    ghost = root.worldbody.add("body", name=GHOST_BODY, mocap=True, pos=HOME)
    ghost.add("geom", name=GHOST_BODY, type="mesh", mesh=obj.find("mesh", VISUAL_GEOM), contype=0,
              conaffinity=0, group=GHOST_GROUP, rgba=(0.2, 0.8, 0.3, 0.35), mass=0.0)  # fmt: skip
    return root


@functools.lru_cache(maxsize=CACHE_SIZE)
def _compiled(root_dir: str, name: str, scale: float, params: PhysicsParams) -> mujoco.MjModel:
    asset = load_object_set(root_dir)[name]
    return mjcf.Physics.from_mjcf_model(scene_model(asset, scale, params)).model.ptr


def compiled_model(objects: ObjectSet, name: str, scale: float, params: PhysicsParams) -> mujoco.MjModel:
    """A fresh copy of the compiled scene model. Compilation is cached per process (the
    first call for a key costs tens of ms; README: 24-101 ms); the copy is the caller's to modify (friction,
    masses), so environments never share model or state."""
    return copy.copy(_compiled(str(objects.root), name, float(scale), params))


VISIBLE_TO_CAMERAS = tuple(int(g in (ARENA_GROUP, VISUAL_GROUP)) for g in range(6))
"""mj_multiRay geom groups: the drawn arena and the object's visual mesh; never the gripper,
the collision parts, the collision planes or the goal ghost."""
assert GRIPPER_GROUP not in (ARENA_GROUP, VISUAL_GROUP) and GHOST_GROUP not in (ARENA_GROUP, VISUAL_GROUP)
