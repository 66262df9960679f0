"""The physics of one scene, with named accessors: "what is the state".

Quaternions are (w, x, y, z); positions are world-frame metres.
"""

from __future__ import annotations

import mujoco
import numpy as np
from dm_control import mujoco as dm_mujoco

from nonprehensile_gym.arena import BIN_CENTER, BIN_SIZE
from nonprehensile_gym.gripper import HOME

OBJECT_JOINT = "object/free/"
VISUAL_GEOM = "object/visual"
GRIPPER_SLIDES = ("gripper/slide_x", "gripper/slide_y", "gripper/slide_z")
GRIPPER_HINGES = ("gripper/hinge_x", "gripper/hinge_y", "gripper/hinge_z")
FINGER_GEOMS = ("gripper/finger_left", "gripper/finger_right")
GHOST_BODY = "goal_ghost"

_BIN_LIMIT = BIN_SIZE / 2 + 0.02  # m: the walls are planes, so beyond this the solver broke

_WARNINGS_THAT_CORRUPT = np.array([
    mujoco.mjtWarning.mjWARN_INERTIA,
    mujoco.mjtWarning.mjWARN_CONTACTFULL,
    mujoco.mjtWarning.mjWARN_CNSTRFULL,
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADCTRL,
], dtype=int)  # fmt: skip


class PoseAlignPhysics(dm_mujoco.Physics):
    """A compiled scene (see :mod:`nonprehensile_gym.scene`) and its state."""

    def _reload_from_data(self, data) -> None:
        super()._reload_from_data(data)
        m, d = self.model.ptr, self.data.ptr
        # raw views: the primitive reads and writes these every few ms of simulated time,
        # and dm_control's named wrappers cost microseconds per access
        self.raw_model, self.raw_data = m, d
        self._qpos, self._qvel, self._ctrl = d.qpos, d.qvel, d.ctrl
        joint = m.joint(OBJECT_JOINT)
        self._cached_ids = {
            "object_qpos": int(joint.qposadr[0]),
            "object_dof": int(joint.dofadr[0]),
            "visual_geom": m.geom(VISUAL_GEOM).id,
            "gripper_qpos": np.array([m.joint(j).qposadr[0] for j in GRIPPER_SLIDES + GRIPPER_HINGES]),
            "gripper_dof": np.array([m.joint(j).dofadr[0] for j in GRIPPER_SLIDES + GRIPPER_HINGES]),
            "finger_geoms": np.array([m.geom(g).id for g in FINGER_GEOMS]),
            "ghost_mocap": int(m.body_mocapid[m.body(GHOST_BODY).id]),
        }

    def _ids(self) -> dict:
        """Addresses of the named elements in qpos, qvel, geoms and mocap bodies."""
        return self._cached_ids

    # ------------------------------------------------------------------ object
    def object_position(self) -> np.ndarray:
        """(3,) object frame origin (its centre of mass), m."""
        i = self._ids()["object_qpos"]
        return self._qpos[i : i + 3].copy()

    def object_quaternion(self) -> np.ndarray:
        """(4,) object orientation, (w, x, y, z)."""
        i = self._ids()["object_qpos"]
        return self._qpos[i + 3 : i + 7].copy()

    def object_pose_matrix(self) -> np.ndarray:
        """(4, 4) homogeneous transform object -> world."""
        return pose_matrix(self.object_position(), self.object_quaternion())

    def set_object_pose(self, position, quaternion) -> None:
        """Place the object (at rest) and recompute positions-derived quantities."""
        ids = self._ids()
        i, j = ids["object_qpos"], ids["object_dof"]
        q = np.asarray(quaternion, dtype=np.float64)
        self.data.qpos[i : i + 7] = (*position, *(q / np.linalg.norm(q)))
        self.data.qvel[j : j + 6] = 0.0
        mujoco.mj_forward(self.model.ptr, self.data.ptr)

    def object_at_rest(self, linear: float, angular: float) -> bool:
        """Whether the object's linear speed (m/s) and angular speed (rad/s) are below these."""
        j = self._ids()["object_dof"]
        v = self._qvel[j : j + 6]
        return bool(v[0] * v[0] + v[1] * v[1] + v[2] * v[2] < linear * linear
                    and v[3] * v[3] + v[4] * v[4] + v[5] * v[5] < angular * angular)  # fmt: skip

    # ------------------------------------------------------------------ gripper
    def tcp_position(self) -> np.ndarray:
        """(3,) fingertip point, world frame, m."""
        return self._qpos[self._ids()["gripper_qpos"][:3]]

    def teleport_gripper(self, position) -> None:
        """Put the gripper (pointing down, at rest) with its fingertip at ``position`` and
        hold it there. Only ever called while the fingers touch nothing."""
        ids = self._ids()
        self.data.qpos[ids["gripper_qpos"]] = (*position, 0.0, 0.0, 0.0)
        self.data.qvel[ids["gripper_dof"]] = 0.0
        self.data.ctrl[:] = (*position, 0.0, 0.0, 0.0)
        mujoco.mj_forward(self.model.ptr, self.data.ptr)

    def set_tcp_target(self, position) -> None:
        """Command the fingertip position (the actuators' setpoints), world frame, m."""
        self._ctrl[:3] = position

    def park_gripper(self) -> None:
        """Move the gripper to ``HOME``, out of reach of the object and of the cameras."""
        self.teleport_gripper(HOME)

    def finger_contacts(self) -> list[int]:
        """Geom ids touched by a finger (after the last forward or step)."""
        fingers = self._ids()["finger_geoms"]
        d = self.raw_data
        touched = []
        for k in range(d.ncon):
            g1, g2 = d.contact.geom1[k], d.contact.geom2[k]
            if g1 in fingers and g2 not in fingers:
                touched.append(int(g2))
            elif g2 in fingers and g1 not in fingers:
                touched.append(int(g1))
        return touched

    # ------------------------------------------------------------------ goal
    def set_ghost_pose(self, position, quaternion) -> None:
        """Place the translucent goal ghost (drawn only; no effect on the dynamics)."""
        k = self._ids()["ghost_mocap"]
        self.data.mocap_pos[k] = position
        self.data.mocap_quat[k] = quaternion

    # ------------------------------------------------------------------ health
    def divergence(self) -> str | None:
        """Why the simulation can no longer be trusted, or None if it can.

        Checks non-finite state, MuJoCo's warnings that signal a corrupted step, and the
        object leaving the bin (impossible with plane walls unless the solver blew up).
        """
        d = self.raw_data
        if not (np.isfinite(self._qpos).all() and np.isfinite(self._qvel).all()):
            return "non-finite state (NaN or inf in qpos/qvel)"
        raised = _WARNINGS_THAT_CORRUPT[d.warning.number[_WARNINGS_THAT_CORRUPT] > 0]
        if len(raised):
            w = int(raised[0])
            return f"MuJoCo warning {mujoco.mjtWarning(w).name} (info {d.warning[w].lastinfo})"
        i = self._cached_ids["object_qpos"]
        x, y, z = self._qpos[i : i + 3]
        if not (abs(x - BIN_CENTER[0]) <= _BIN_LIMIT[0] and abs(y - BIN_CENTER[1]) <= _BIN_LIMIT[1]
                and BIN_CENTER[2] - 0.02 < z < BIN_CENTER[2] + 1.0):  # fmt: skip
            return f"object left the bin (position {np.round([x, y, z], 3).tolist()} m)"
        return None


def pose_matrix(position, quaternion) -> np.ndarray:
    """(4, 4) homogeneous transform from a position (3,) and a quaternion (w, x, y, z)."""
    mat = np.empty(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quaternion, dtype=np.float64))
    out = np.eye(4)
    out[:3, :3] = mat.reshape(3, 3)
    out[:3, 3] = position
    return out
