"""The bin arena: floor, walls, lights and the three depth cameras of the HACMan task.

World frame as in HACMan: the robot base at the origin, x away from it, z up; the top of
the bin floor is centred at ``BIN_CENTER``. Floor and walls collide as planes (half-spaces),
so the object can never leave the bin; the thin wall boxes are only drawn.
"""

from __future__ import annotations

import numpy as np
from dm_control import mjcf

from nonprehensile_gym.constants import CONDIM, FRICTION, TIMESTEP
from nonprehensile_gym.contact import CONE, INTEGRATOR, NOSLIP_ITERATIONS, SOLIMP, SOLREF

BIN_CENTER = np.array([0.5, 0.0, 0.065])
"""Centre of the top of the bin floor, world frame, m."""

BIN_SIZE = np.array([0.45, 0.54])
"""Inner floor extents (x, y), m."""

WALL_HEIGHT = 0.107
"""Drawn height of the bin walls, m (as collision planes they are unbounded)."""

CAMERAS = {
    # name: (position, fovy in degrees); every camera looks at the bin centre
    "front": ((1.0, 0.0, 0.715), 45.0),
    "left": ((0.2, 0.4, 0.365), 60.0),
    "right": ((0.2, -0.4, 0.365), 60.0),
}
"""The depth cameras of the HACMan task: world positions (m) and vertical fields of view."""

OVERVIEW_CAMERA = "overview"
"""Name of the rendering camera (a three-quarter view of the whole bin; never ray-cast)."""

ARENA_GROUP = 0
"""Geom group of the drawn arena (ray-cast by the depth cameras)."""

PLANE_GROUP = 2
"""Geom group of the collision planes (never ray-cast: the drawn floor stands for them)."""


def look_at_xyaxes(position, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """MJCF ``xyaxes`` (6,) of a camera at ``position`` looking at ``target``.

    MuJoCo cameras look along their -z axis with +y up in the image.
    """
    forward = np.asarray(target, float) - np.asarray(position, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    image_up = np.cross(right, forward)
    return np.concatenate([right, image_up])


def bin_arena(friction=FRICTION) -> mjcf.RootElement:
    """The arena model: options, floor and wall planes, drawn bin, lights, cameras.

    Args:
        friction: (sliding, torsional, rolling) of floor and walls. MuJoCo combines a
            contact's two geoms by taking the max, so the object's and the bin's values
            should agree (the benchmark's are equal).
    """
    root = mjcf.RootElement(model="pose_align_bin")
    root.option.timestep = TIMESTEP
    root.option.cone = CONE
    root.option.noslip_iterations = NOSLIP_ITERATIONS
    root.option.integrator = INTEGRATOR
    root.compiler.angle = "radian"
    root.visual.headlight.ambient = (0.35, 0.35, 0.35)
    root.visual.map.znear = 0.01
    root.visual.quality.shadowsize = 2048
    texture = root.asset.add("texture", name="floor_tex", type="2d", builtin="checker", width=256, height=256,
                             rgb1=(0.72, 0.72, 0.7), rgb2=(0.66, 0.66, 0.64))  # fmt: skip
    material = root.asset.add("material", name="floor_mat", texture=texture, texrepeat=(6, 6))

    hx, hy = BIN_SIZE / 2
    cx, cy, floor = BIN_CENTER
    wb = root.worldbody
    wb.add("light", name="top", pos=(cx, cy, 1.5), dir=(0, 0, -1), diffuse=(0.6, 0.6, 0.6), castshadow=True)
    wb.add("light", name="side", pos=(cx + 1.0, cy - 1.0, 1.2), dir=(-1, 1, -1), diffuse=(0.3, 0.3, 0.3))
    # collision: floor and four inward-facing wall planes (normals along their +z)
    contact = dict(type="plane", size=(1, 1, 0.01), friction=friction, condim=CONDIM, solref=SOLREF,
                   solimp=SOLIMP, group=PLANE_GROUP, rgba=(0, 0, 0, 0))  # fmt: skip
    wb.add("geom", name="floor", pos=(cx, cy, floor), **contact)
    for name, pos, zaxis in (
        ("wall_px", (cx + hx, cy, floor), (-1, 0, 0)),
        ("wall_nx", (cx - hx, cy, floor), (1, 0, 0)),
        ("wall_py", (cx, cy + hy, floor), (0, -1, 0)),
        ("wall_ny", (cx, cy - hy, floor), (0, 1, 0)),
    ):
        wb.add("geom", name=name, pos=pos, zaxis=zaxis, **contact)
    # drawn bin (seen by the cameras; never collides)
    drawn = dict(type="box", contype=0, conaffinity=0, group=ARENA_GROUP)
    wb.add("geom", name="floor_visual", pos=(cx, cy, floor - 0.005), size=(hx + 0.01, hy + 0.01, 0.005),
           material=material, **drawn)  # fmt: skip
    wall_rgba = (0.55, 0.6, 0.68, 1.0)
    t, h = 0.005, WALL_HEIGHT / 2
    for name, pos, size in (
        ("wall_px_visual", (cx + hx + t, cy, floor + h), (t, hy + 2 * t, h)),
        ("wall_nx_visual", (cx - hx - t, cy, floor + h), (t, hy + 2 * t, h)),
        ("wall_py_visual", (cx, cy + hy + t, floor + h), (hx, t, h)),
        ("wall_ny_visual", (cx, cy - hy - t, floor + h), (hx, t, h)),
    ):
        wb.add("geom", name=name, pos=pos, size=size, rgba=wall_rgba, **drawn)
    for name, (pos, fovy) in CAMERAS.items():
        wb.add("camera", name=name, pos=pos, xyaxes=look_at_xyaxes(pos, BIN_CENTER), fovy=fovy)
    overview = (cx + 0.55, cy - 0.55, floor + 0.55)
    wb.add("camera", name=OVERVIEW_CAMERA, pos=overview, xyaxes=look_at_xyaxes(overview, BIN_CENTER), fovy=45.0)
    return root
