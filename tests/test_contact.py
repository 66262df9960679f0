"""The contact model's and the retreat's promises: a full press sinks the finger and the
object at most 2 mm for the lightest and the heaviest object, and a hooked object is
freed without being lifted, the gripper never teleported while touching it."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from nonprehensile_gym.arena import BIN_CENTER
from nonprehensile_gym.config import TaskConfig
from nonprehensile_gym.constants import SCALE_FACTORS
from nonprehensile_gym.gripper import MAX_FORCE
from nonprehensile_gym.objects.mjcf import COLLISION_GROUP
from nonprehensile_gym.primitive import FrameHook, PokeParams, poke, precontact_reason
from nonprehensile_gym.task import PoseAlignTask

MAX_PENETRATION = 0.002
"""m: the bound on finger-object and object-bin penetration."""

MAX_RETREAT_LIFT = 0.01
"""m: how far the gripper may lift an object while freeing itself."""


def _scene(name: str, scale: float, pose_index: int = 0) -> PoseAlignTask:
    """A task whose physics holds ``name`` at ``scale`` resting in its stable pose
    ``pose_index`` at the bin centre, the gripper parked."""
    task = PoseAlignTask(TaskConfig(split="all", objects=(name,)))
    pose = task.objects[name].stable_poses[pose_index]
    initial = np.array([*BIN_CENTER[:2], BIN_CENTER[2] + scale * pose.height + 0.001, *pose.quat])
    task.reset(np.random.default_rng(0), options={"object": name, "scale": scale, "initial_pose": initial})
    return task


def _world_points(task: PoseAlignTask) -> np.ndarray:
    pose = task.physics.object_pose_matrix()
    return task.episode.surface_points @ pose[:3, :3].T + pose[:3, 3]


def _extreme_objects(objects) -> list[tuple[str, float]]:
    """(name, scale) of the lightest and the heaviest object the environment can draw."""
    volumes = {n: objects[n].mass_properties.volume for n in objects.names("all")}
    lightest, heaviest = min(volumes, key=volumes.get), max(volumes, key=volumes.get)
    return [(lightest, min(SCALE_FACTORS)), (heaviest, max(SCALE_FACTORS))]


@pytest.mark.parametrize("which", [0, 1], ids=["lightest", "heaviest"])
def test_a_full_press_sinks_at_most_2_mm(procedural44, which):
    """The finger pressed down on the object's top with the full force bound: neither the
    finger into the object nor the object into the floor sinks more than 2 mm, and the
    object is not squeezed out (it stays where it was, slow)."""
    name, scale = _extreme_objects(procedural44)[which]
    task = _scene(name, scale)
    physics = task.physics
    model, data = physics.model.ptr, physics.data.ptr
    points = _world_points(task)
    centre = physics.object_position()
    near = np.linalg.norm(points[:, :2] - centre[:2], axis=1) < 0.01
    top = points[near, 2].max()
    start = np.array([centre[0], centre[1], top + 0.005])
    physics.teleport_gripper(start)
    finger_depth = floor_depth = speed = 0.0
    saturated = 0
    steps = 500  # 1 s: the setpoint goes 6 cm/s down to 9 cm below the top, then holds
    for i in range(steps):
        physics.set_tcp_target(start - (0.0, 0.0, min(0.095, 0.06 * i * model.opt.timestep)))
        mujoco.mj_step(model, data)
        finger, floor = physics.contact_penetrations()
        finger_depth, floor_depth = max(finger_depth, finger), max(floor_depth, floor)
        speed = max(speed, physics.object_speed())
        saturated += bool(data.actuator_force[2] <= -0.999 * MAX_FORCE)
    assert physics.divergence() is None
    assert saturated > steps // 3, "the press never reached the force bound: the test would prove nothing"
    assert finger_depth <= MAX_PENETRATION, f"{name} x{scale}: finger sank {1e3 * finger_depth:.2f} mm"
    assert floor_depth <= MAX_PENETRATION, f"{name} x{scale}: sank {1e3 * floor_depth:.2f} mm into the floor"
    assert np.linalg.norm(physics.object_position()[:2] - centre[:2]) < 0.01, "the press squeezed it out"
    assert speed < 0.5, f"the press launched the object ({speed:.2f} m/s)"


def _hook_in_the_cup(task: PoseAlignTask) -> np.ndarray:
    """The deepest point inside the upright mug that a finger can reach straight down from
    a collision-free pre-contact pose: (3,) world, m."""
    physics = task.physics
    model, data = physics.model.ptr, physics.data.ptr
    centre = physics.object_position()
    body = model.geom_bodyid[physics.visual_geom]
    parts_only = np.array([g == COLLISION_GROUP for g in range(6)], dtype=np.uint8)
    best, best_z = None, np.inf
    geomid = np.zeros(1, dtype=np.int32)
    for dx in np.linspace(-0.04, 0.04, 17):
        for dy in np.linspace(-0.04, 0.04, 17):
            origin = np.array([centre[0] + dx, centre[1] + dy, BIN_CENTER[2] + 0.3])
            dist = mujoco.mj_ray(model, data, origin, np.array([0.0, 0.0, -1.0]), parts_only, 1, -1, geomid)
            if dist < 0 or model.geom_bodyid[geomid[0]] != body:
                continue
            z = origin[2] - dist
            point = np.array([*origin[:2], z])
            if z < best_z and not precontact_reason(physics, point, np.array([0.0, 0.0, 1.0])):
                best, best_z = point, z
    return best


HOOK_MOTIONS = ((0.0, -1.0, -0.3), (0.0, 1.0, 0.0), (-1.0, 0.0, 0.3))
"""Motions that drag a mug by the inner wall of its cup (down-and-sideways, sideways,
up-and-sideways)."""


def _hooked_poke(task: PoseAlignTask, point: np.ndarray, motion) -> dict:
    """Poke straight down into the cup at ``point`` and push along ``motion``; record what
    the retreat did. Returns {"hooked": the finger dragged the mug > 1 cm and still touched
    it when the retreat began, "lift": the mug's largest rise (m) during the retreat while
    touched, "parked_touching": one flag per park, "result": the PokeResult}."""
    physics = task.physics
    parked_touching = []
    park = physics.park_gripper

    def checked_park():
        parked_touching.append(bool(physics.finger_contacts()))
        park()

    physics.park_gripper = checked_park
    start = physics.object_position()
    record = {"moved": 0.0, "lift": 0.0, "touching": None, "base": None}

    def sample():
        touching = bool(physics.finger_contacts())
        position = physics.object_position()
        if hook.phase == "push":
            record["moved"] = max(record["moved"], float(np.linalg.norm(position[:2] - start[:2])))
        elif hook.phase == "retreat":
            if record["base"] is None:
                record["base"], record["touching"] = position[2], touching
            if touching:
                record["lift"] = max(record["lift"], float(position[2] - record["base"]))

    hook = FrameHook(every=5, callback=sample)
    result = poke(physics, point, np.array([0.0, 0.0, 1.0]), np.asarray(motion, dtype=float), frame_hook=hook)
    physics.park_gripper = park
    return {"hooked": bool(record["moved"] > 0.01 and record["touching"]), "lift": record["lift"],
            "parked_touching": parked_touching, "result": result}  # fmt: skip


@pytest.mark.slow
def test_a_hooked_mug_is_freed_without_being_lifted_or_teleported(procedural44):
    """A finger lowered into an upright mug and pushed sideways drags the mug by the inner
    wall of its cup: the hook that used to carry mugs up and drop them. The retreat frees
    the finger: the mug never rises more than 1 cm while touched during it, and the
    gripper is parked (teleported) only when it touches nothing."""
    hooks = 0
    for name in (n for n in procedural44.names("all") if procedural44[n].category == "mug"):
        for k in range(min(3, len(procedural44[name].stable_poses))):
            task = _scene(name, 1.0, k)
            point = _hook_in_the_cup(task)
            if point is None or _world_points(task)[:, 2].max() - point[2] < 0.03:
                continue  # not upright: no cup to reach into
            state = task.physics.save_state()
            for motion in HOOK_MOTIONS:
                task.physics.restore_state(state)
                out = _hooked_poke(task, point, motion)
                assert out["result"].valid and out["result"].error is None
                if not out["hooked"]:
                    continue
                hooks += 1
                where = f"{name} pose {k} motion {motion}"
                assert out["lift"] <= MAX_RETREAT_LIFT, f"{where}: the retreat lifted it {out['lift']:.3f} m"
                assert out["parked_touching"], f"{where}: never parked"
                assert not any(out["parked_touching"]), f"{where}: parked while touching"
                assert not out["result"].stuck, where
    assert hooks >= 3, f"only {hooks} pokes hooked a mug: the test would prove little"


def test_bad_poke_params_raise_value_errors():
    for bad in ({"retreat_step": 0.0}, {"carry_guard": -0.01}, {"max_lead": float("nan")}, {"pushes": -1}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            PokeParams(**bad)


def test_a_blocked_push_does_not_lunge_when_the_object_gives_way(procedural44):
    """The finger presses down on the heaviest object's top, blocked at the force bound;
    the object then vanishes (moved out of reach, as if it had given way at once). The
    setpoint never leads the fingertip by more than the push lead, so the freed finger is
    no faster than the force bound can make it over that lead (plus the ramp's speed): it
    catches up with its ramp instead of shooting the centimetres the ramp ran ahead."""
    from nonprehensile_gym.gripper import HAND_MASS
    from nonprehensile_gym.primitive import _Runner

    name, scale = _extreme_objects(procedural44)[1]
    task = _scene(name, scale)
    physics = task.physics
    params = PokeParams()
    points = _world_points(task)
    centre = physics.object_position()
    top = points[np.linalg.norm(points[:, :2] - centre[:2], axis=1) < 0.01, 2].max()
    start = np.array([centre[0], centre[1], top + 0.005])
    depth = 0.06  # the setpoint ramps 6 cm down in 0.5 s, 5.5 cm into the object
    physics.teleport_gripper(start)
    slides = physics._ids()["gripper_dof"][:3]
    record = {"lead": 0.0, "blocked_at": None, "speed": 0.0}
    t0 = physics.data.time

    def sample():
        tcp = physics.tcp_position()
        record["lead"] = max(record["lead"], float(np.linalg.norm(physics.data.ctrl[:3] - tcp)))
        if record["blocked_at"] is None:
            if physics.data.time - t0 >= 0.35:  # blocked for 0.3 s, the ramp 4 cm below the finger
                record["blocked_at"] = float(tcp[2])
                physics.set_object_pose(centre + np.array([0.0, 0.0, 0.5]), physics.object_quaternion())
        else:
            record["speed"] = max(record["speed"], float(np.linalg.norm(physics.data.qvel[slides])))

    _Runner(physics, FrameHook(every=1, callback=sample)).move(start - (0, 0, depth), params.push_time,
                                                               params.push_lead)  # fmt: skip
    assert record["blocked_at"] > top - MAX_PENETRATION, "the finger was not blocked: the test would prove nothing"
    assert record["lead"] <= params.push_lead + 1e-9
    reach = np.sqrt(2.0 * MAX_FORCE / HAND_MASS * params.push_lead) + depth / params.push_time
    assert record["speed"] <= reach, f"the freed finger lunged at {record['speed']:.2f} m/s (bound {reach:.2f})"


@pytest.mark.parametrize("speed", [0.5, 1.0, 2.0])
def test_an_impact_sinks_less_than_one_timestep_of_travel(procedural44, speed):
    """The lightest object falls flat onto the floor at ``speed`` (no gravity, every phase of
    the impact within a step): the deepest penetration is below speed * timestep, the distance
    it travels in the step before the contact is found, and the contact stops it in that step
    (a stiffer contact cannot do better; only a shorter step can)."""
    name, scale = _extreme_objects(procedural44)[0]
    deepest = 0.0
    for phase in np.linspace(0.0, 1.0, 5, endpoint=False):
        task = _scene(name, scale)
        physics = task.physics
        model, data = physics.model.ptr, physics.data.ptr
        gravity = model.opt.gravity.copy()
        model.opt.gravity[:] = 0.0
        try:
            j, q = physics._ids()["object_dof"], physics._ids()["object_qpos"]
            data.qpos[q + 2] += 0.01 + phase * speed * model.opt.timestep
            data.qvel[j : j + 6] = (0.0, 0.0, -speed, 0.0, 0.0, 0.0)
            mujoco.mj_forward(model, data)
            for _ in range(round(0.02 / speed / model.opt.timestep) + 10):
                mujoco.mj_step(model, data)
                deepest = max(deepest, physics.contact_penetrations()[1])
            assert physics.divergence() is None
        finally:
            model.opt.gravity[:] = gravity
    assert 0.0 < deepest < speed * model.opt.timestep
