"""Rotation and pose maths, in one place.

Conventions everywhere in the package: quaternions are (w, x, y, z) (MuJoCo's), unit
length; a pose is a position (3,) in m and a quaternion, or the (4, 4) homogeneous
transform object -> world built from them. Only numpy and MuJoCo's own quaternion
routines are used, so that the runtime and the asset tools compute the same bits.
"""

from __future__ import annotations

import mujoco
import numpy as np


def rotation_matrix(quaternion) -> np.ndarray:
    """(3, 3) rotation matrix of a quaternion (w, x, y, z)."""
    mat = np.empty(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quaternion, dtype=np.float64))
    return mat.reshape(3, 3)


def pose_matrix(position, quaternion) -> np.ndarray:
    """(4, 4) homogeneous transform from a position (3,) m and a quaternion (w, x, y, z)."""
    out = np.eye(4)
    out[:3, :3] = rotation_matrix(quaternion)
    out[:3, 3] = position
    return out


def transform(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) homogeneous transform to (N, 3) points; returns (N, 3)."""
    return points @ matrix[:3, :3].T + matrix[:3, 3]


def quat_multiply(a, b) -> np.ndarray:
    """(4,) Hamilton product a * b (rotate by b, then by a)."""
    out = np.empty(4)
    mujoco.mju_mulQuat(out, np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))
    return out


def quat_conjugate(q) -> np.ndarray:
    """(4,) the inverse rotation of a unit quaternion."""
    return np.asarray(q, dtype=np.float64) * (1.0, -1.0, -1.0, -1.0)


def rotate_vector(quaternion, vector) -> np.ndarray:
    """(3,) ``vector`` rotated by ``quaternion``."""
    out = np.empty(3)
    mujoco.mju_rotVecQuat(out, np.asarray(vector, dtype=np.float64), np.asarray(quaternion, dtype=np.float64))
    return out


def yaw_quaternion(yaw: float) -> np.ndarray:
    """(4,) rotation by ``yaw`` rad about world +z."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def rotation_angle(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Rotation angle between unit quaternions (..., 4), rad, in [0, pi]."""
    dot = np.abs(np.sum(np.asarray(q0) * np.asarray(q1), axis=-1))
    return 2.0 * np.arccos(np.clip(dot, -1.0, 1.0))


def random_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 4) uniformly distributed unit quaternions (w, x, y, z), w >= 0."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q * np.where(q[:, :1] < 0, -1.0, 1.0)


def up_in_object(quat: np.ndarray) -> np.ndarray:
    """World +z expressed in the object frame for (..., 4) quaternions: (..., 3).

    The object's resting face is the one whose outward normal is -up, so this vector
    identifies a stable pose up to yaw."""
    w, x, y, z = np.moveaxis(np.asarray(quat), -1, 0)
    # third row of R(q), i.e. R^T e_z
    return np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1)


FACE_CHANGE_ANGLE = float(np.deg2rad(20.0))
"""rad: two orientations whose ``tilt_angle`` exceeds this rest on different faces, by the rule of
the poke and planar-policy analyses (``benchmarks/primitive.py``, ``experiments/diversity.py`` and
``experiments/face_changes.py``: what one poke did, whether a planar policy left its face)."""

GOAL_FACE_CHANGE_ANGLE = float(np.deg2rad(45.0))
"""rad: a start and a goal whose ``tilt_angle`` exceeds this rest on different faces, so the goal
needs a face change (and an episode that ends within it of the goal's up direction ended on the
goal's face), by the rule of the planner's solvability study and of the Table 1 protocol, which
sorts its episodes by it so that its face-change figures compare with the planner's. Coarser than
``FACE_CHANGE_ANGLE``: resting poses up to 45 deg apart count as one face. Of procedural44's 2,334
pairs of stable poses of one object, 389 lie within 45 deg (90 within 20), nearly all of them
round objects (bottles, pill bottles, cans, salt shakers, cups, plant containers) lying on their
side a roll apart, which a push reaches; a face change by this rule is a flip, topple or stand-up."""


def tilt_angle(quaternion_a, quaternion_b) -> float:
    """Angle between the up-vectors (object frame) of two orientations, rad in [0, pi]: how
    far apart their resting faces are, ignoring yaw."""
    cos = float(np.dot(up_in_object(quaternion_a), up_in_object(quaternion_b)))
    return float(np.arccos(np.clip(cos, -1.0, 1.0)))


def final_tilt_deg(object_pose, goal_pose) -> float:
    """deg in [0, 180]: the angle between the object's up direction and the goal's, both in the
    object frame (``tilt_angle`` of the poses' quaternions), i.e. which face the object was left on
    relative to the goal's, whatever its yaw. object_pose, goal_pose: (7,) position (m) and
    quaternion (w, x, y, z), as the env's ``info["object_pose"]`` and ``info["goal_pose"]``."""
    return float(np.degrees(tilt_angle(np.asarray(object_pose)[3:7], np.asarray(goal_pose)[3:7])))


def canonical_yaw(quat: np.ndarray) -> np.ndarray:
    """Rotate ``quat`` about world z so that the object's x axis (or y, if x is nearly
    vertical) points along world +x in projection. Removes the arbitrary yaw of a drop."""
    mat = rotation_matrix(quat)
    axis = mat[:, 0] if np.hypot(*mat[:2, 0]) > 0.3 else mat[:, 1]
    out = quat_multiply(yaw_quaternion(-np.arctan2(axis[1], axis[0])), quat)
    return out / np.linalg.norm(out)
