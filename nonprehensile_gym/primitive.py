"""The poke primitive: contact point + normal + motion parameters -> a push, simulated.

Sequence (fingertip = TCP, n = outward surface normal at the contact point p):
1. pre-contact: teleport the gripper (in free space) to p + 4 cm n; the poke is invalid
   if the fingers would be in collision there or the point is out of the workspace;
2. approach: p + 2 cm n, then p (0.25 s each);
3. push three times, each to (current TCP + 3 cm * motion), 0.5 s each;
4. retreat 3 cm along n, then lift until the fingers touch nothing (never teleporting
   while in contact), then park the gripper out of the way;
5. settle: simulate until the object is at rest (linear and angular speed under
   thresholds for 0.1 s) or 2 s have passed. HACMan always settled 2 s.

Motion is commanded as a linear ramp of the position actuators' setpoints; the actuators'
force limits bound every push. The simulation's health is checked every ``HEALTH_EVERY``
steps: a diverged state stops the primitive and is reported, never hidden.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from nonprehensile_gym.constants import TIMESTEP
from nonprehensile_gym.gripper import WORKSPACE_HIGH, WORKSPACE_LOW
from nonprehensile_gym.physics import PoseAlignPhysics

SETPOINT_EVERY = 25
"""Physics steps between setpoint updates of a motion ramp (50 ms; the position
actuators' damping smooths the steps)."""

REST_CHECK_EVERY = 10
"""Physics steps between at-rest checks while settling (20 ms)."""

HEALTH_EVERY = 50
"""Physics steps between health checks (0.1 s): MuJoCo's warnings and a non-finite state
persist, so a later check still catches them; every phase also ends with a check."""


@dataclass(frozen=True)
class PokeParams:
    """Parameters of the poke primitive (REFERENCE: HACMan's values where it had them)."""

    precontact_offset: float = 0.04  # m along n
    approach_offset: float = 0.02  # m along n
    push_distance: float = 0.03  # m per push per unit of motion
    pushes: int = 3
    approach_time: float = 0.25  # s per approach move
    push_time: float = 0.5  # s per push
    retreat_distance: float = 0.03  # m along n
    retreat_time: float = 0.25  # s
    lift_step: float = 0.05  # m per lift while the fingers still touch something
    max_settle_time: float = 2.0  # s
    rest_linear_speed: float = 0.005  # m/s
    rest_angular_speed: float = 0.05  # rad/s
    rest_hold_time: float = 0.1  # s below both thresholds


@dataclass
class PokeResult:
    """What a poke did.

    Attributes:
        valid: False if no motion ran (pre-contact in collision or out of reach).
        reason: why a poke was invalid, or "".
        steps: physics steps simulated (motion + settling).
        settle_steps: of those, spent settling.
        error: a divergence message if the simulation broke, else None.
    """

    valid: bool
    reason: str = ""
    steps: int = 0
    settle_steps: int = 0
    error: str | None = None


class _Diverged(Exception):
    pass


class _Runner:
    """Steps the physics in chunks, counting steps and checking health."""

    def __init__(self, physics: PoseAlignPhysics):
        self.physics = physics
        self.model, self.data = physics.model.ptr, physics.data.ptr
        self.steps = 0
        self._checked = 0

    def step(self, n: int) -> None:
        mujoco.mj_step(self.model, self.data, nstep=n)
        self.steps += n
        if self.steps - self._checked >= HEALTH_EVERY:
            self.check()

    def check(self) -> None:
        self._checked = self.steps
        error = self.physics.divergence()
        if error is not None:
            raise _Diverged(error)

    def move(self, target: np.ndarray, duration: float) -> None:
        """Ramp the TCP setpoint linearly from where it is to ``target`` over ``duration``."""
        start = self.data.ctrl[:3].copy()
        target = np.clip(target, WORKSPACE_LOW, WORKSPACE_HIGH)
        updates = max(1, round(duration / TIMESTEP / SETPOINT_EVERY))
        for k in range(1, updates + 1):
            self.physics.set_tcp_target(start + (target - start) * (k / updates))
            self.step(SETPOINT_EVERY)


def settle(physics: PoseAlignPhysics, params: PokeParams = PokeParams()) -> tuple[int, str | None]:
    """Simulate until the object rests (see PokeParams) or ``max_settle_time`` passes.

    Returns:
        (steps, error): physics steps used, and a divergence message or None.
    """
    runner = _Runner(physics)
    try:
        _settle(runner, params)
    except _Diverged as e:
        return runner.steps, str(e)
    return runner.steps, None


def _settle(runner: _Runner, params: PokeParams) -> None:
    hold = max(1, round(params.rest_hold_time / TIMESTEP / REST_CHECK_EVERY))
    budget = round(params.max_settle_time / TIMESTEP / REST_CHECK_EVERY)
    calm = 0
    for _ in range(budget):
        runner.step(REST_CHECK_EVERY)
        calm = calm + 1 if runner.physics.object_at_rest(params.rest_linear_speed, params.rest_angular_speed) else 0
        if calm >= hold:
            break
    runner.check()


def precontact_reason(physics: PoseAlignPhysics, point: np.ndarray, normal: np.ndarray,
                      params: PokeParams = PokeParams()) -> str:  # fmt: skip
    """Why the gripper cannot start a poke at ``point`` with normal ``normal`` ("" if it can).
    Leaves the gripper parked."""
    pre = point + params.precontact_offset * normal
    if np.any(pre < WORKSPACE_LOW) or np.any(pre > WORKSPACE_HIGH):
        return "pre-contact pose out of the workspace"
    physics.teleport_gripper(pre)
    touched = physics.finger_contacts()
    physics.park_gripper()
    if touched:
        return "pre-contact pose in collision"
    return ""


def poke(physics: PoseAlignPhysics, point: np.ndarray, normal: np.ndarray, motion: np.ndarray,
         params: PokeParams = PokeParams()) -> PokeResult:  # fmt: skip
    """Execute one poke (see the module docstring) and let the object settle.

    Args:
        point: (3,) contact point on the object's surface, world frame, m.
        normal: (3,) outward unit surface normal at ``point``.
        motion: (3,) motion parameters in [-1, 1].
    """
    normal = np.asarray(normal, dtype=np.float64)
    normal = normal / np.linalg.norm(normal)
    reason = precontact_reason(physics, point, normal, params)
    if reason:
        return PokeResult(valid=False, reason=reason)
    runner = _Runner(physics)
    settle_steps = 0
    try:
        physics.teleport_gripper(point + params.precontact_offset * normal)
        runner.move(point + params.approach_offset * normal, params.approach_time)
        runner.move(point, params.approach_time)
        for _ in range(params.pushes):
            runner.move(physics.tcp_position() + params.push_distance * np.asarray(motion), params.push_time)
        runner.move(physics.tcp_position() + params.retreat_distance * normal, params.retreat_time)
        lift = physics.tcp_position()
        while physics.finger_contacts() and lift[2] < WORKSPACE_HIGH[2]:
            lift = lift + (0.0, 0.0, params.lift_step)
            runner.move(lift, params.retreat_time)
        runner.check()
        physics.park_gripper()
        before = runner.steps
        _settle(runner, params)
        settle_steps = runner.steps - before
    except _Diverged as e:
        return PokeResult(valid=True, steps=runner.steps, settle_steps=settle_steps, error=str(e))
    return PokeResult(valid=True, steps=runner.steps, settle_steps=settle_steps)
