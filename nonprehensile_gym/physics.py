"""The physics of one scene, with named accessors: "what is the state".

Quaternions are (w, x, y, z); positions are world-frame metres.
"""

from __future__ import annotations

import mujoco
import numpy as np
from dm_control import mujoco as dm_mujoco

from nonprehensile_gym.arena import BIN_CENTER, BIN_SIZE
from nonprehensile_gym.geometry import pose_matrix
from nonprehensile_gym.gripper import FINGER_GEOMS, HINGE_JOINTS, HOME, SLIDE_JOINTS
from nonprehensile_gym.objects.mjcf import VISUAL_GEOM
from nonprehensile_gym.scene import GHOST_BODY, GRIPPER_MODEL, OBJECT_JOINT, OBJECT_MODEL, scoped

BIN_ESCAPE_MARGIN = 0.02
"""The walls and floor are planes, so an object centre this far (m) beyond them means the
solver broke, not that the object left."""

MAX_OBJECT_HEIGHT = 1.0
"""An object centre higher than this above the floor (m) was launched by a broken step."""

_FULL_STATE = mujoco.mjtState.mjSTATE_INTEGRATION | mujoco.mjtState.mjSTATE_WARMSTART
"""What ``save_state`` keeps: the integration state and the solver's warm start (without
it, a restored simulation starts the constraint solver elsewhere and differs in the last
bits)."""

_BIN_LIMIT = BIN_SIZE / 2 + BIN_ESCAPE_MARGIN

_FINGER, _OBJECT_PART, _BIN_PLANE = 1, 2, 3
"""Geom kinds for classifying contacts (distinct factors, so a pair's product names it)."""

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
        gripper_joints = [m.joint(scoped(GRIPPER_MODEL, j)) for j in SLIDE_JOINTS + HINGE_JOINTS]
        self._cached_ids = {
            "object_qpos": int(joint.qposadr[0]),
            "object_dof": int(joint.dofadr[0]),
            "visual_geom": m.geom(scoped(OBJECT_MODEL, VISUAL_GEOM)).id,
            "gripper_qpos": np.array([j.qposadr[0] for j in gripper_joints]),
            "gripper_dof": np.array([j.dofadr[0] for j in gripper_joints]),
            "finger_geoms": np.array([m.geom(scoped(GRIPPER_MODEL, g)).id for g in FINGER_GEOMS]),
            "ghost_mocap": int(m.body_mocapid[m.body(GHOST_BODY).id]),
        }
        # per geom: 1 finger, 2 object collision part, 3 bin plane, 0 anything else; the
        # product over a contact's two geoms names the pair (2: finger-object, 6: object-bin)
        kinds = np.zeros(m.ngeom, dtype=np.int8)
        body = m.geom_bodyid[self._cached_ids["visual_geom"]]
        kinds[(m.geom_bodyid == body) & (m.geom_contype > 0)] = _OBJECT_PART
        kinds[m.geom_type == mujoco.mjtGeom.mjGEOM_PLANE] = _BIN_PLANE
        kinds[self._cached_ids["finger_geoms"]] = _FINGER
        self._contact_kinds = kinds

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

    def object_speed(self) -> float:
        """Linear speed of the object's centre of mass, m/s."""
        j = self._ids()["object_dof"]
        return float(np.linalg.norm(self._qvel[j : j + 3]))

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

    # ------------------------------------------------------------------ model and state
    @property
    def visual_geom(self) -> int:
        """Geom id of the object's visual mesh (what the depth cameras see)."""
        return self._cached_ids["visual_geom"]

    def reset_state(self) -> None:
        """MuJoCo's default state (everything at the model's reference pose, time 0)."""
        mujoco.mj_resetData(self.raw_model, self.raw_data)

    def set_bin_and_object_friction(self, friction) -> None:
        """Set (sliding, torsional, rolling) friction of every colliding geom but the
        fingers: the object's parts and the bin's planes (MuJoCo combines a pair by max,
        so object-bin contacts take this value; the fingers keep their own)."""
        m = self.raw_model
        colliding = m.geom_contype > 0
        fingers = np.isin(np.arange(m.ngeom), self._cached_ids["finger_geoms"])
        m.geom_friction[colliding & ~fingers] = friction

    def simulate(self, nstep: int) -> None:
        """Advance ``nstep`` physics steps with the current controls (no checks: callers
        check ``divergence()``)."""
        mujoco.mj_step(self.raw_model, self.raw_data, nstep=int(nstep))

    def save_state(self) -> np.ndarray:
        """Everything the next steps depend on: time, qpos, qvel, act, controls, applied
        forces, mocap poses (the goal ghost) and the solver's warm start, as one float64
        array. ``restore_state`` of it continues bit for bit as if nothing happened since."""
        m, d = self.raw_model, self.raw_data
        state = np.empty(mujoco.mj_stateSize(m, _FULL_STATE))
        mujoco.mj_getState(m, d, state, _FULL_STATE)
        return state

    def restore_state(self, state: np.ndarray) -> None:
        """Return to a ``save_state`` of this physics, with MuJoCo's warning counters
        cleared (the saved state was healthy) and derived quantities recomputed."""
        m, d = self.raw_model, self.raw_data
        if np.shape(state) != (mujoco.mj_stateSize(m, _FULL_STATE),):
            raise ValueError(f"state: expected shape ({mujoco.mj_stateSize(m, _FULL_STATE)},) from save_state(), "
                             f"got {np.shape(state)}")  # fmt: skip
        mujoco.mj_setState(m, d, np.asarray(state, dtype=np.float64), _FULL_STATE)
        d.warning.number[:] = 0
        mujoco.mj_forward(m, d)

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
                and BIN_CENTER[2] - BIN_ESCAPE_MARGIN < z < BIN_CENTER[2] + MAX_OBJECT_HEIGHT):  # fmt: skip
            return f"object left the bin (position {np.round([x, y, z], 3).tolist()} m)"
        return None

    # ------------------------------------------------------------------ contact depths
    def contact_penetrations(self) -> tuple[float, float]:
        """Deepest current penetrations (after the last forward or step), m, >= 0:
        (finger-object, object-bin), the bin being the floor and wall planes. Read from
        MuJoCo's signed contact distances (negative = overlap)."""
        finger, floor, _ = self.contact_summary()
        return finger, floor

    def contact_summary(self) -> tuple[float, float, bool]:
        """``contact_penetrations()`` and ``fingers_touch_object()`` in one pass over the
        contacts (a monitor reads them every physics step): (finger-object depth m,
        object-bin depth m, whether a finger touches the object)."""
        d = self.raw_data
        n = d.ncon
        if n == 0:
            return 0.0, 0.0, False
        pair = self._contact_pairs()
        depth = -d.contact.dist[:n]
        finger, floor = pair == _FINGER * _OBJECT_PART, pair == _OBJECT_PART * _BIN_PLANE
        touching = bool(finger.any())
        return (max(0.0, float(depth[finger].max())) if touching else 0.0,
                max(0.0, float(depth[floor].max())) if floor.any() else 0.0, touching)  # fmt: skip

    def fingers_touch_object(self) -> bool:
        """Whether a finger touches the object (after the last forward or step)."""
        return bool(np.any(self._contact_pairs() == _FINGER * _OBJECT_PART))

    def _contact_pairs(self) -> np.ndarray:
        """(ncon,) product of the two geoms' kinds of each current contact."""
        d = self.raw_data
        n = d.ncon
        return self._contact_kinds[d.contact.geom1[:n]] * self._contact_kinds[d.contact.geom2[:n]]

