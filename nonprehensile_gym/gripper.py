"""A floating, closed two-finger gripper shaped like the Panda hand, pointing down.

The body frame's origin is the fingertip point (the tool centre point, TCP): the middle of
the closed fingers' lower faces. Three slide joints (world x, y, z: their positions are the
TCP position in the world) and three hinges (about the body's x, y, z) are driven by
position actuators with bounded force and torque, so the gripper pushes with bounded
force and can never be driven through the object. Gravity is compensated. Only the
fingers collide; the rest of the hand (palm, finger pads, flange, wrist: shaped like the
Panda hand's) is drawn only and has no mass, so that it changes no number of an episode.
"""

from __future__ import annotations

import numpy as np
from dm_control import mjcf

from nonprehensile_gym.arena import BIN_CENTER
from nonprehensile_gym.constants import CONDIM
from nonprehensile_gym.contact import FINGER_FRICTION, SOLIMP, SOLREF

SLIDE_JOINTS = ("slide_x", "slide_y", "slide_z")
"""Names of the slide joints (and of their actuators) along world x, y, z; qpos = TCP, m."""

HINGE_JOINTS = ("hinge_x", "hinge_y", "hinge_z")
"""Names of the hinge joints (and of their actuators) about the body's x, y, z, rad."""

FINGER_GEOMS = ("finger_left", "finger_right")
"""Names of the colliding finger geoms (the only geoms of the gripper that collide)."""

GRIPPER_GROUP = 4
"""Geom group of the gripper (drawn; never ray-cast by the depth cameras)."""

FINGER_HALF_SIZE = (0.01, 0.01, 0.0225)
"""Half-extents (x, y, z) of each closed finger, m: two fingers side by side in y."""

HOME = BIN_CENTER + np.array([0.0, 0.0, 0.55])
"""Where the gripper waits between pokes (TCP, world frame, m): above the bin, out of reach."""

WORKSPACE_LOW = BIN_CENTER + np.array([-0.4, -0.45, -0.01])
WORKSPACE_HIGH = BIN_CENTER + np.array([0.4, 0.45, 0.6])
"""TCP limits of the slide joints, world frame, m. A poke outside them is unreachable."""

MAX_FORCE = 20.0
"""Force bound of each slide actuator, N (the objects weigh grams)."""

MAX_TORQUE = 2.0
"""Torque bound of each hinge actuator, N m."""

POSITION_GAIN = 2000.0  # N/m: 1 cm of error already saturates MAX_FORCE
ANGLE_GAIN = 50.0  # N m/rad
HAND_MASS = 0.7  # kg, the Panda hand's

VISUAL_MARGIN = 0.00025
"""How far (m) the drawn fingers stand out of the colliding finger boxes on every side, so
that they cover them (a coplanar face would flicker) yet read as the contact surface."""

PAD_HEIGHT = 0.015
"""Height of the dark fingertip pads above the fingertip, m."""

# colours of the drawn hand (rgba): palm, fingers, flange and finger slot, pads and wrist
_WHITE, _LIGHT = (0.94, 0.94, 0.93, 1.0), (0.8, 0.8, 0.8, 1.0)
_GREY, _DARK = (0.55, 0.56, 0.58, 1.0), (0.2, 0.2, 0.22, 1.0)


def gripper() -> mjcf.RootElement:
    """The gripper model; attach it to the world (its joints are world-aligned slides)."""
    root = mjcf.RootElement(model="gripper")
    body = root.worldbody.add("body", name="hand", gravcomp=1.0)
    for i, (axis, name) in enumerate(zip(np.eye(3), SLIDE_JOINTS)):
        body.add("joint", name=name, type="slide", axis=axis, range=(WORKSPACE_LOW[i], WORKSPACE_HIGH[i]),
                 damping=5.0, armature=0.1)  # fmt: skip
    for axis, name in zip(np.eye(3), HINGE_JOINTS):
        body.add("joint", name=name, type="hinge", axis=axis, range=(-0.5, 0.5), damping=0.5,
                 armature=0.01)  # fmt: skip
    body.add("inertial", pos=(0, 0, 0.08), mass=HAND_MASS, diaginertia=(0.003, 0.001, 0.003))
    hx, hy, hz = FINGER_HALF_SIZE
    finger = dict(type="box", size=(hx, hy / 2, hz), group=GRIPPER_GROUP, rgba=(0.85, 0.85, 0.85, 1.0),
                  friction=FINGER_FRICTION, condim=CONDIM, solref=SOLREF, solimp=SOLIMP, mass=0.0)  # fmt: skip
    body.add("geom", name=FINGER_GEOMS[0], pos=(0, hy / 2, hz), **finger)
    body.add("geom", name=FINGER_GEOMS[1], pos=(0, -hy / 2, hz), **finger)
    _add_hand_visuals(body)
    body.add("site", name="tcp", pos=(0, 0, 0), size=(0.004,), rgba=(1, 0, 0, 1), group=GRIPPER_GROUP)
    for i, name in enumerate(SLIDE_JOINTS):
        root.actuator.add("position", name=name, joint=name, kp=POSITION_GAIN,
                          dampratio=1.0, ctrlrange=(WORKSPACE_LOW[i], WORKSPACE_HIGH[i]),
                          forcerange=(-MAX_FORCE, MAX_FORCE))  # fmt: skip
    for name in HINGE_JOINTS:
        root.actuator.add("position", name=name, joint=name, kp=ANGLE_GAIN,
                          dampratio=1.0, ctrlrange=(-0.5, 0.5), forcerange=(-MAX_TORQUE, MAX_TORQUE))  # fmt: skip
    return root


def _add_hand_visuals(body) -> None:
    """Draw the hand as a Panda hand (m, body frame: TCP at the origin, fingers along -z):
    two closed fingers (light grey, dark pads at the tips, a dark seam between them) under
    a white palm with rounded ends, long along y (the closing axis), and a slim flange and
    wrist above it.

    Drawn only: no collision (contype = conaffinity = 0), no mass (mass 0; the body's
    explicit ``inertial`` fixes its mass and inertia anyway), group ``GRIPPER_GROUP``
    (shown in renders, never ray-cast by the depth cameras).
    """
    drawn = dict(contype=0, conaffinity=0, group=GRIPPER_GROUP, mass=0.0)
    hx, hy, hz = FINGER_HALF_SIZE
    e = VISUAL_MARGIN
    top = 2 * hz  # the fingers' upper end, where the palm starts
    for side, y in (("left", hy / 2), ("right", -hy / 2)):
        body.add("geom", name=f"finger_{side}_visual", type="box", pos=(0, y, (PAD_HEIGHT + top) / 2),
                 size=(hx + e, hy / 2 + e, (top - PAD_HEIGHT) / 2 + e), rgba=_LIGHT, **drawn)  # fmt: skip
        body.add("geom", name=f"pad_{side}_visual", type="box", pos=(0, y, PAD_HEIGHT / 2),
                 size=(hx + e, hy / 2 + e, PAD_HEIGHT / 2 + e), rgba=_DARK, **drawn)  # fmt: skip
    body.add("geom", name="finger_seam_visual", type="box", pos=(0, 0, hz), size=(hx + 2 * e, 0.0008, hz + e),
             rgba=_DARK, **drawn)  # fmt: skip
    # palm: a box with half-cylinder ends, about 0.7 x the Panda hand (a smaller hand hides
    # less of the object); the cylinders stop short of the box's faces, which would flicker
    px, py, pz = 0.02, 0.045, 0.021
    body.add("geom", name="palm_visual", type="box", pos=(0, 0, top + pz), size=(px, py, pz), rgba=_WHITE,
             **drawn)  # fmt: skip
    for side, y in (("left", py), ("right", -py)):
        body.add("geom", name=f"palm_{side}_visual", type="cylinder", pos=(0, y, top + pz), zaxis=(1, 0, 0),
                 size=(pz, px - 0.0005), rgba=_WHITE, **drawn)  # fmt: skip
    body.add("geom", name="finger_slot_visual", type="box", pos=(0, 0, top), size=(hx + 0.004, 0.025, 0.002),
             rgba=_GREY, **drawn)  # fmt: skip
    flange, wrist, radius = 0.004, 0.014, 0.019  # half-heights and radius
    body.add("geom", name="flange_visual", type="cylinder", pos=(0, 0, top + 2 * pz + flange),
             size=(radius, flange), rgba=_DARK, **drawn)  # fmt: skip
    body.add("geom", name="wrist_visual", type="cylinder", pos=(0, 0, top + 2 * pz + 2 * flange + wrist),
             size=(radius, wrist), rgba=_LIGHT, **drawn)  # fmt: skip
