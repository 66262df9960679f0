"""A floating, closed two-finger gripper shaped like the Panda hand, pointing down.

The body frame's origin is the fingertip point (the tool centre point, TCP): the middle of
the closed fingers' lower faces. Three slide joints (world x, y, z: their positions are the
TCP position in the world) and three hinges (about the body's x, y, z) are driven by
position actuators with bounded force and torque, so the gripper pushes with bounded
force and can never be driven through the object. Gravity is compensated. Only the
fingers collide; the hand is drawn only.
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
    drawn = dict(contype=0, conaffinity=0, group=GRIPPER_GROUP, mass=0.0)
    body.add("geom", name="hand_visual", type="box", pos=(0, 0, 2 * hz + 0.03), size=(0.03, 0.1, 0.03),
             rgba=(0.95, 0.95, 0.95, 1.0), **drawn)  # fmt: skip
    body.add("geom", name="flange_visual", type="cylinder", pos=(0, 0, 2 * hz + 0.08), size=(0.04, 0.02),
             rgba=(0.2, 0.2, 0.2, 1.0), **drawn)  # fmt: skip
    body.add("site", name="tcp", pos=(0, 0, 0), size=(0.004,), rgba=(1, 0, 0, 1), group=GRIPPER_GROUP)
    for i, name in enumerate(SLIDE_JOINTS):
        root.actuator.add("position", name=name, joint=name, kp=POSITION_GAIN,
                          dampratio=1.0, ctrlrange=(WORKSPACE_LOW[i], WORKSPACE_HIGH[i]),
                          forcerange=(-MAX_FORCE, MAX_FORCE))  # fmt: skip
    for name in HINGE_JOINTS:
        root.actuator.add("position", name=name, joint=name, kp=ANGLE_GAIN,
                          dampratio=1.0, ctrlrange=(-0.5, 0.5), forcerange=(-MAX_TORQUE, MAX_TORQUE))  # fmt: skip
    return root
