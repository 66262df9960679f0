"""The poke primitive: contact point + normal + motion parameters -> a push, simulated.

Sequence (fingertip = TCP, n = outward surface normal at the contact point p):
1. pre-contact: teleport the gripper (in free space) to p + 4 cm n; the poke is invalid
   if the fingers would be in collision there or the point is out of the workspace;
2. approach: p + 2 cm n, then p (0.25 s each);
3. push three times, each to (current TCP + 3 cm * motion), 0.5 s each; the setpoint never
   leads the fingertip by more than ``max_lead`` in the approach (1 cm, where the position
   actuator's force reaches its bound) and ``push_lead`` in the pushes (3 cm, one push), so
   a blocked finger presses with the full force but cannot lunge far when the object gives way;
4. retreat without lifting the object: stop pushing (the setpoint jumps to where the
   fingertip is), then back off in 5 mm steps until the fingers touch nothing, trying in
   turn the contact normal as it has turned with the object, the reverse of the motion,
   the original normal, straight up, then sideways. A direction along which the object rises with the
   finger (by more than ``carry_guard``) is a hook: the finger goes back along it and tries
   the next. Only once the fingers touch nothing is the gripper parked (teleported) out of
   the way; if no direction frees them, the gripper holds where it is while the object
   settles (``PokeResult.stuck``) and is parked after that only if it is then free;
5. settle: simulate until the object is at rest (linear and angular speed under
   thresholds for 0.1 s) or 2 s have passed. HACMan always settled 2 s.

Motion is commanded as a linear ramp of the position actuators' setpoints; the actuators'
force limits bound every push. The simulation's health is checked every ``HEALTH_EVERY``
steps: a diverged state stops the primitive and is reported, never hidden.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

from nonprehensile_gym.constants import TIMESTEP
from nonprehensile_gym.geometry import quat_conjugate, quat_multiply, rotate_vector
from nonprehensile_gym.gripper import MAX_FORCE, POSITION_GAIN, WORKSPACE_HIGH, WORKSPACE_LOW
from nonprehensile_gym.physics import PoseAlignPhysics

MIN_NORMAL_LENGTH = 1e-6
"""A contact normal shorter than this (before normalisation) has no direction: the poke is
invalid rather than a NaN teleport."""

MAX_LEAD = MAX_FORCE / POSITION_GAIN
"""How far (m) the setpoint may run ahead of the fingertip in the approach: 1 cm, where the
actuator reaches its 20 N bound, so a finger that meets the object early presses with the
full force but cannot lunge into it."""

PUSH_LEAD = 0.03
"""How far (m) the setpoint may run ahead of the fingertip in the pushes: 3 cm, one push's
full length (HACMan's controller chases a target up to 3 cm ahead). A blocked finger then
presses with up to the force bound on every axis, not only along the lead, which is what
tips a box over its far edge: the privileged planner flips the cube in 0.75 of its greedy
6D episodes against 0.35 with the 1 cm cap, and no cap at all gives the same 0.75. A freed
finger can lunge at most this far (about 1.3 m/s at the force bound), not the up to 9 cm
an uncapped ramp runs ahead (docs/design.md, "The push")."""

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
    max_lead: float = MAX_LEAD  # m the setpoint may lead the TCP in the approach (full force, no lunge)
    push_lead: float = PUSH_LEAD  # m the setpoint may lead the TCP in the pushes
    push_time: float = 0.5  # s per push
    retreat_step: float = 0.005  # m per back-off step while the fingers still touch something
    retreat_step_time: float = 0.025  # s per back-off step (0.2 m/s)
    retreat_distance: float = 0.04  # m, the longest back-off along one direction
    carry_guard: float = 0.005  # m the object may rise with the finger before a direction is dropped
    max_settle_time: float = 2.0  # s
    rest_linear_speed: float = 0.005  # m/s
    rest_angular_speed: float = 0.05  # rad/s
    rest_hold_time: float = 0.1  # s below both thresholds

    def __post_init__(self):
        for name in ("precontact_offset", "approach_offset", "approach_time", "max_lead", "push_lead", "push_time",
                     "retreat_step", "retreat_step_time", "retreat_distance", "carry_guard", "max_settle_time",
                     "rest_linear_speed", "rest_angular_speed", "rest_hold_time"):  # fmt: skip
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0 < value < float("inf")):
                raise ValueError(f"{name}: must be a positive finite number, got {value!r}")
        if not (isinstance(self.pushes, int) and self.pushes >= 0) or isinstance(self.pushes, bool):
            raise ValueError(f"pushes: must be an integer >= 0, got {self.pushes!r}")
        if self.push_distance < 0:
            raise ValueError(f"push_distance: must be >= 0 m, got {self.push_distance!r}")


@dataclass
class PokeResult:
    """What a poke did.

    Attributes:
        valid: False if no motion ran (pre-contact in collision or out of reach).
        reason: why a poke was invalid, or "".
        steps: physics steps simulated (motion + settling).
        settle_steps: of those, spent settling.
        error: a divergence message if the simulation broke, else None.
        stuck: True if no retreat direction freed the fingers, so the gripper was held
            in place (never teleported while touching) while the object settled.
    """

    valid: bool
    reason: str = ""
    steps: int = 0
    settle_steps: int = 0
    error: str | None = None
    stuck: bool = False


class _Diverged(Exception):
    pass


@dataclass
class FrameHook:
    """Calls ``callback()`` every ``every`` physics steps of a primitive (to record video
    frames of the motion). It only reads the simulation: the steps are the same calls in
    smaller chunks, so an episode is bit for bit the same with or without it."""

    every: int
    callback: Callable[[], None]
    _since: int = 0
    phase: str = ""  # set by poke(): "approach", "push", "retreat" or "settle"

    def __post_init__(self):
        if self.every < 1:
            raise ValueError(f"every: must be >= 1 physics step, got {self.every!r}")


class _Runner:
    """Steps the physics in chunks, counting steps and checking health."""

    def __init__(self, physics: PoseAlignPhysics, frame_hook: FrameHook | None = None):
        self.physics = physics
        self.model, self.data = physics.model.ptr, physics.data.ptr
        self.steps = 0
        self._checked = 0
        self.frame_hook = frame_hook

    def step(self, n: int) -> None:
        hook = self.frame_hook
        if hook is None:
            mujoco.mj_step(self.model, self.data, nstep=n)
        else:
            left = n
            while left > 0:
                k = min(left, hook.every - hook._since)
                mujoco.mj_step(self.model, self.data, nstep=k)
                left -= k
                hook._since += k
                if hook._since == hook.every:
                    hook._since = 0
                    hook.callback()
        self.steps += n
        if self.steps - self._checked >= HEALTH_EVERY:
            self.check()

    def check(self) -> None:
        self._checked = self.steps
        error = self.physics.divergence()
        if error is not None:
            raise _Diverged(error)

    def move(self, target: np.ndarray, duration: float, max_lead: float | None = None) -> None:
        """Ramp the TCP setpoint linearly from where it is to ``target`` over ``duration``.

        ``max_lead`` (m): the setpoint is kept at most this far ahead of the fingertip. A
        blocked finger still presses with the force of that lead, but when the object gives
        way the finger can only lunge that far (not to a setpoint centimetres beyond it),
        which is what launched gram-scale objects at metres per second.
        """
        start = self.data.ctrl[:3].copy()
        target = np.clip(target, WORKSPACE_LOW, WORKSPACE_HIGH)
        updates = max(1, round(duration / TIMESTEP / SETPOINT_EVERY))
        for k in range(1, updates + 1):
            goal = start + (target - start) * (k / updates)
            if max_lead is not None:
                tcp = self.physics.tcp_position()
                lead = float(np.linalg.norm(goal - tcp))
                if lead > max_lead:
                    goal = tcp + (goal - tcp) * (max_lead / lead)
            self.physics.set_tcp_target(goal)
            self.step(SETPOINT_EVERY)


def settle(physics: PoseAlignPhysics, params: PokeParams = PokeParams(),
           frame_hook: FrameHook | None = None) -> tuple[int, str | None]:  # fmt: skip
    """Simulate until the object rests (see PokeParams) or ``max_settle_time`` passes.

    Returns:
        (steps, error): physics steps used, and a divergence message or None.
    """
    runner = _Runner(physics, frame_hook)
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
         params: PokeParams = PokeParams(), frame_hook: FrameHook | None = None) -> PokeResult:  # fmt: skip
    """Execute one poke (see the module docstring) and let the object settle.

    Args:
        point: (3,) contact point on the object's surface, world frame, m.
        normal: (3,) outward unit surface normal at ``point``.
        motion: (3,) motion parameters in [-1, 1].
        frame_hook: optional, called every ``frame_hook.every`` physics steps of the
            motion and the settling (video recording); changes nothing in the simulation.
    """
    normal = np.asarray(normal, dtype=np.float64)
    length = np.linalg.norm(normal)
    if not (np.isfinite(length) and length > MIN_NORMAL_LENGTH):
        # a voxel that averaged the two sides of a thin wall has no outward direction
        return PokeResult(valid=False, reason="contact normal undefined (zero or non-finite)")
    normal = normal / length
    runner = _Runner(physics, frame_hook)
    if physics.finger_contacts():
        # still held against the object by a stuck poke: free it first, never teleport it
        try:
            freed = _retreat(runner, params, [np.array(d, dtype=np.float64) for d in _UNSTICK_DIRECTIONS])
            runner.check()
        except _Diverged as e:
            return PokeResult(valid=False, reason="gripper stuck", steps=runner.steps, error=str(e))
        if not freed:
            return PokeResult(valid=False, reason="the gripper is still in contact after the last poke",
                              steps=runner.steps, stuck=True)  # fmt: skip
        physics.park_gripper()
    reason = precontact_reason(physics, point, normal, params)
    if reason:
        return PokeResult(valid=False, reason=reason, steps=runner.steps)
    motion = np.asarray(motion, dtype=np.float64)
    settle_steps, stuck = 0, False

    def phase(name: str) -> None:
        if frame_hook is not None:
            frame_hook.phase = name

    try:
        phase("approach")
        physics.teleport_gripper(point + params.precontact_offset * normal)
        runner.move(point + params.approach_offset * normal, params.approach_time, params.max_lead)
        runner.move(point, params.approach_time, params.max_lead)
        contact_quat = physics.object_quaternion()
        phase("push")
        for _ in range(params.pushes):
            target = physics.tcp_position() + params.push_distance * motion
            runner.move(target, params.push_time, params.push_lead)
        phase("retreat")
        freed = _retreat(runner, params, _retreat_directions(physics, normal, motion, contact_quat))
        runner.check()
        if freed:
            physics.park_gripper()
        phase("settle")
        before = runner.steps
        _settle(runner, params)
        settle_steps = runner.steps - before
        if not freed:
            # the object has settled against the held fingers; park only if that freed them
            stuck = bool(physics.finger_contacts())
            if not stuck:
                physics.park_gripper()
    except _Diverged as e:
        return PokeResult(valid=True, steps=runner.steps, settle_steps=settle_steps, error=str(e))
    return PokeResult(valid=True, steps=runner.steps, settle_steps=settle_steps, stuck=stuck)


_UNSTICK_DIRECTIONS = ((0, 0, 1), (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0))
"""Back-off directions of a gripper left touching by a stuck poke (up, then sideways)."""


def _retreat_directions(physics: PoseAlignPhysics, normal: np.ndarray, motion: np.ndarray,
                        contact_quat: np.ndarray) -> list[np.ndarray]:  # fmt: skip
    """Unit back-off directions, most likely to free the finger first: the contact normal
    turned with the object since contact (the way the finger came in, relative to the
    object), the reverse of the motion, the original normal, straight up; then sideways
    (the horizontal parts of the first two, and the four horizontal axes) for a finger
    caught under an overhang such as a handle."""
    turned = rotate_vector(quat_multiply(physics.object_quaternion(), quat_conjugate(contact_quat)), normal)
    flat = np.array([1.0, 1.0, 0.0])
    candidates = [turned, -motion, normal, np.array([0.0, 0.0, 1.0]), turned * flat, -motion * flat,
                  *np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0]])]  # fmt: skip
    directions: list[np.ndarray] = []
    for c in candidates:
        length = np.linalg.norm(c)
        if length < MIN_NORMAL_LENGTH:
            continue
        c = c / length
        if all(np.dot(c, d) < 0.99 for d in directions):  # skip near-duplicates
            directions.append(c)
    return directions


def _retreat(runner: _Runner, params: PokeParams, directions: list[np.ndarray]) -> bool:
    """Back the fingers off the object without lifting it; True once they touch nothing.

    Pushing stops first (the setpoint is set to the fingertip, so the force-bounded press
    ends within a few ms). Along each direction the fingertip steps ``retreat_step`` at a
    time until the fingers are free; if the object's centre of mass rises more than
    ``carry_guard`` above where it was when the retreat began, the object is riding on
    the finger (a hook), so the finger returns along the same steps and the next
    direction is tried.
    """
    physics = runner.physics
    physics.set_tcp_target(physics.tcp_position())
    runner.step(SETPOINT_EVERY)
    if not physics.finger_contacts():
        return True
    base_height = physics.object_position()[2]
    steps = max(1, int(np.ceil(params.retreat_distance / params.retreat_step)))
    for direction in directions:
        start = physics.tcp_position().copy()
        taken = 0
        for taken in range(1, steps + 1):
            runner.move(start + taken * params.retreat_step * direction, params.retreat_step_time)
            if not physics.finger_contacts():
                return True
            if physics.object_position()[2] - base_height > params.carry_guard:
                break
        for back in range(taken - 1, -1, -1):  # undo this direction along the same steps
            runner.move(start + back * params.retreat_step * direction, params.retreat_step_time)
            if not physics.finger_contacts():
                return True
    return not physics.finger_contacts()
