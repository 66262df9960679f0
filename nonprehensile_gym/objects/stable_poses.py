"""Stable resting poses by drop-and-settle in MuJoCo: the 6D goal distribution.

Many copies of the object are dropped at once from random orientations onto a floor with
the benchmark's contact parameters. The copies do not collide with one another (collision
bitmasks), so one simulation does the work of many. The settled orientations are clustered
up to yaw by the world "up" direction expressed in the object frame; each cluster's most
typical member is then re-settled alone, its yaw made canonical, and kept only if it stays
at rest for ``verify_time``.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
from dm_control import mjcf

from nonprehensile_gym.constants import CONDIM, FRICTION, OBJECT_DENSITY, TIMESTEP
from nonprehensile_gym.contact import CONE, NOSLIP_ITERATIONS, SOLIMP, SOLREF
from nonprehensile_gym.geometry import canonical_yaw, random_quaternions, rotation_angle, up_in_object
from nonprehensile_gym.objects.library import ObjectAsset, StablePose
from nonprehensile_gym.objects.mjcf import object_fragment

_FLOOR_BITS, _OBJECT_BITS = 1, 2


@dataclass(frozen=True)
class DropSettings:
    """Parameters of the stable-pose search (stored with every object)."""

    drops: int = 64
    seed: int = 0
    settle_time: float = 3.0  # s, before the at-rest check
    check_time: float = 0.5  # s, the at-rest check of a drop
    rest_position_tol: float = 5e-4  # m, motion allowed during a check
    rest_angle_tol_deg: float = 0.5
    cluster_angle_deg: float = 10.0  # up-vectors closer than this are one pose
    verify_time: float = 1.0  # s, a kept pose must stay put this long, alone
    verify_position_tol: float = 1e-3  # m
    verify_angle_tol_deg: float = 1.0


def floor_scene(asset: ObjectAsset, copies: int, spacing: float = 0.25) -> mjcf.RootElement:
    """A floor plane (z = 0) and ``copies`` free copies of the object on an x-y grid.

    The copies collide with the floor only. The floor has the object's friction and the
    bin's contact model (:mod:`nonprehensile_gym.contact`: cone, noslip, solref, solimp),
    so that the object-floor contact is exactly the environment's.
    """
    root = mjcf.RootElement(model=f"{asset.name}_floor")
    root.option.timestep = TIMESTEP
    root.option.cone = CONE
    root.option.noslip_iterations = NOSLIP_ITERATIONS
    root.worldbody.add(
        "geom", name="floor", type="plane", size=(2, 2, 0.1), friction=FRICTION, condim=CONDIM,
        solref=SOLREF, solimp=SOLIMP, contype=_FLOOR_BITS, conaffinity=_OBJECT_BITS,
    )  # fmt: skip
    side = int(np.ceil(np.sqrt(copies)))
    for k in range(copies):
        fragment = object_fragment(
            asset, visual=False, density=OBJECT_DENSITY, contype=_OBJECT_BITS, conaffinity=_FLOOR_BITS,
            model_name=f"copy{k}",
        )  # fmt: skip
        frame = root.attach(fragment)
        frame.pos = ((k % side) * spacing, (k // side) * spacing, 0.0)
        frame.add("freejoint")
    return root


def _compile(root: mjcf.RootElement) -> tuple[mujoco.MjModel, mujoco.MjData]:
    physics = mjcf.Physics.from_mjcf_model(root)
    model = physics.model.ptr
    return model, mujoco.MjData(model)


def find_stable_poses(
    asset: ObjectAsset, settings: DropSettings = DropSettings()
) -> tuple[list[StablePose], dict]:
    """Drop, settle, cluster, re-settle and verify; return the stable poses and statistics.

    Returns:
        poses: most probable first; probabilities sum to 1 over the kept poses.
        stats: {"settled": drops at rest, "clusters": found, "rejected": clusters that did
            not stay at rest alone}.

    Raises:
        RuntimeError: no pose survived verification.
    """
    rng = np.random.default_rng(settings.seed)
    n = settings.drops
    radius = float(np.max(np.linalg.norm(np.load(asset.root / asset.metadata["surface_points"]), axis=1)))
    model, data = _compile(floor_scene(asset, n))
    qpos = data.qpos.reshape(n, 7)
    qpos[:, 2] = radius + 0.005  # no copy starts in contact
    qpos[:, 3:] = random_quaternions(rng, n)
    mujoco.mj_forward(model, data)
    mujoco.mj_step(model, data, nstep=round(settings.settle_time / TIMESTEP))
    before = qpos.copy()
    mujoco.mj_step(model, data, nstep=round(settings.check_time / TIMESTEP))
    moved = np.linalg.norm(qpos[:, :3] - before[:, :3], axis=1)
    turned = rotation_angle(qpos[:, 3:], before[:, 3:])
    settled = (moved < settings.rest_position_tol) & (turned < np.deg2rad(settings.rest_angle_tol_deg))
    quats = qpos[settled, 3:].copy()
    if len(quats) == 0:
        raise RuntimeError(f"{asset.name}: no drop came to rest in {settings.settle_time} s")

    clusters = _cluster(up_in_object(quats), np.deg2rad(settings.cluster_angle_deg))
    verifier = _Verifier(asset, settings)
    kept: list[tuple[np.ndarray, float, int]] = []
    rejected = 0
    for members, representative in clusters:
        result = verifier.resettle(canonical_yaw(quats[representative]), radius)
        if result is None:
            rejected += 1
            continue
        quat, height = result
        # two clusters may settle into the same pose once alone: merge them
        up = up_in_object(quat)
        for j, (q, h, count) in enumerate(kept):
            if np.dot(up_in_object(q), up) > np.cos(np.deg2rad(settings.cluster_angle_deg)):
                kept[j] = (q, h, count + len(members))
                break
        else:
            kept.append((quat, height, len(members)))
    if not kept:
        raise RuntimeError(f"{asset.name}: no stable pose stayed at rest in verification")
    total = sum(count for _, _, count in kept)
    kept.sort(key=lambda k: -k[2])
    poses = [
        StablePose(tuple(round(float(v), 9) for v in q), round(float(h), 7), round(count / total, 6))
        for q, h, count in kept
    ]
    stats = {"settled": int(settled.sum()), "clusters": len(clusters), "rejected": rejected}
    return poses, stats


def _cluster(up: np.ndarray, angle: float) -> list[tuple[np.ndarray, int]]:
    """Greedy density clustering of unit vectors (n, 3): repeatedly take the vector with
    the most unassigned neighbours within ``angle`` as a cluster centre and claim them.

    Returns [(member indices, representative index)], largest cluster first.
    """
    near = up @ up.T > np.cos(angle)
    free = np.ones(len(up), dtype=bool)
    clusters = []
    while free.any():
        counts = (near & free[None, :]).sum(axis=1) * free
        centre = int(np.argmax(counts))
        members = np.flatnonzero(near[centre] & free)
        clusters.append((members, centre))
        free[members] = False
    return clusters


class _Verifier:
    """Re-settles one pose alone on the floor and checks it then stays at rest."""

    def __init__(self, asset: ObjectAsset, settings: DropSettings):
        self.settings = settings
        self.model, self.data = _compile(floor_scene(asset, 1))

    def resettle(self, quat: np.ndarray, radius: float) -> tuple[np.ndarray, float] | None:
        s, model, data = self.settings, self.model, self.data
        mujoco.mj_resetData(model, data)
        data.qpos[:7] = (0.0, 0.0, radius + 0.002, *quat)
        mujoco.mj_forward(model, data)
        mujoco.mj_step(model, data, nstep=round(s.settle_time / TIMESTEP))
        # the resting pose, yaw canonical again (it may have drifted while settling)
        quat = canonical_yaw(data.qpos[3:7].copy())
        height = float(data.qpos[2])
        # verify the pose as it will be stored (rounded): under the stiff contact a pose
        # balanced on an edge can stay put exactly and still fall from the rounded one
        quat = np.array([round(float(v), 9) for v in quat])
        height = round(height, 7)
        if not stays_at_rest(model, data, quat, height, s.verify_time, s.verify_position_tol,
                             np.deg2rad(s.verify_angle_tol_deg)):  # fmt: skip
            return None
        return quat, height


def stays_at_rest(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    quat: np.ndarray,
    height: float,
    duration: float,
    position_tol: float,
    angle_tol: float,
) -> bool:
    """Place the single free object of ``model`` at (0, 0, height) with orientation
    ``quat`` and zero velocity, simulate ``duration`` s, and report whether it moved less
    than ``position_tol`` (m) and turned less than ``angle_tol`` (rad)."""
    mujoco.mj_resetData(model, data)
    data.qpos[:7] = (0.0, 0.0, height, *quat)
    mujoco.mj_forward(model, data)
    mujoco.mj_step(model, data, nstep=round(duration / TIMESTEP))
    moved = float(np.linalg.norm(data.qpos[:3] - (0.0, 0.0, height)))
    turned = float(rotation_angle(data.qpos[3:7], np.asarray(quat)))
    return bool(np.isfinite(moved) and moved < position_tol and turned < angle_tol)
