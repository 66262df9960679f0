"""Point-cloud observations from virtual depth cameras, rendered by ray casting.

Each camera is a pinhole at the pose of an MJCF camera of the arena. Its pixels' rays are
cast with ``mujoco.mj_multiRay`` against the drawn arena and the object's visual mesh only
(never the gripper, the collision parts or the goal ghost), so observations need no GPU
and no display, and they are exactly reproducible. A ray's hit geom id is ground-truth
segmentation; ``mj_multiRay`` also returns the hit surface's normal, which the poke
primitive uses as the contact normal.

Pipeline: cast -> optional depth noise and dropout -> crop to the bin -> voxel-downsample
(object 5 mm, background 2 cm) -> resample to exactly ``num_points`` object and
``num_points`` background points with the environment's seeded generator. How the cast
stays cheap is in :class:`DepthCameras`.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from nonprehensile_gym.arena import ARENA_GROUP, BIN_CENTER, BIN_SIZE, CAMERAS
from nonprehensile_gym.scene import VISIBLE_TO_CAMERAS

OBJECT_VOXEL = 0.005
"""Voxel size of the object points, m."""

BACKGROUND_VOXEL = 0.02
"""Voxel size of the background points, m."""

CROP_LOW = np.array([*(BIN_CENTER[:2] - BIN_SIZE / 2), BIN_CENTER[2] - 0.01])
CROP_HIGH = np.array([*(BIN_CENTER[:2] + BIN_SIZE / 2), BIN_CENTER[2] + 0.5])
"""Points outside this world-frame box (the bin's inside, up to 50 cm) are dropped, m."""

BACKGROUND_STRIDE = 2
"""Background points come from every 2nd pixel in each image direction (see DepthCameras)."""

MAX_RAY_DISTANCE = 5.0
"""Rays that hit nothing nearer than this (m) return no point."""


class ObservationError(RuntimeError):
    """The cameras saw no point of the object (it cannot happen in a healthy bin)."""


@dataclass(frozen=True)
class DepthNoise:
    """A depth-camera noise model for sim-to-real studies (zero by default).

    Attributes:
        depth_std: standard deviation of additive Gaussian noise on each ray's depth, m.
        depth_std_per_m: further standard deviation per metre of depth (structured-light
            sensors degrade with range), m/m.
        dropout: probability that a pixel returns no depth at all.
    """

    depth_std: float = 0.0
    depth_std_per_m: float = 0.0
    dropout: float = 0.0

    def __post_init__(self):
        for name in ("depth_std", "depth_std_per_m"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"depth_noise.{name}: must be a finite number >= 0 (m), got {value!r}")
        if not (0.0 <= self.dropout < 1.0):
            raise ValueError(f"depth_noise.dropout: must be in [0, 1), got {self.dropout!r}")

    @property
    def active(self) -> bool:
        return self.depth_std > 0 or self.depth_std_per_m > 0 or self.dropout > 0


@dataclass
class PointCloud:
    """A segmented point cloud, world frame.

    Attributes:
        object_points: (N, 3) float64, m.
        object_normals: (N, 3) float64, outward unit surface normals at those points.
        background_points: (M, 3) float64, m.
    """

    object_points: np.ndarray
    object_normals: np.ndarray
    background_points: np.ndarray


class DepthCameras:
    """The arena's depth cameras as ray casters.

    Cameras are fixed in the world, so every pixel's world ray is computed once. Two
    exact savings and one documented approximation keep a 3 x 128 x 128 observation in a
    few milliseconds:
    - rays that miss the crop box cannot give a point and are never cast;
    - a ray can only hit the object if it meets the visual mesh's bounding sphere and
      bounding box (in the geom frame): object points come from every such ray, at full
      resolution, exactly as a full cast would give them;
    - the arena is static, so its depth along every background ray is cast once per
      scene; each observation re-casts only the rays near the object, where the object
      may hide the arena (exact as well);
    - background points come from every ``BACKGROUND_STRIDE``-th pixel in each image
      direction (they are voxelised at 2 cm, far coarser than that grid).

    Args:
        model: a compiled scene.
        resolution: (height, width) pixels of every camera.
        names: MJCF camera names (default: the three of the HACMan task).
    """

    def __init__(self, model: mujoco.MjModel, resolution: tuple[int, int] = (128, 128),
                 names: tuple[str, ...] = tuple(CAMERAS)):  # fmt: skip
        height, width = resolution
        self.camera_ids = [model.camera(n).id for n in names]
        self.resolution = (int(height), int(width))
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)  # camera poses (static: they hang from the world)
        rows, cols = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
        stride = (((rows % BACKGROUND_STRIDE) == 0) & ((cols % BACKGROUND_STRIDE) == 0)).ravel()
        arena_only = np.array([int(g == ARENA_GROUP) for g in range(6)], dtype=np.uint8)
        self._cameras = []
        for cid in self.camera_ids:
            focal = (height / 2) / np.tan(np.deg2rad(model.cam_fovy[cid]) / 2)
            u = (cols + 0.5 - width / 2) / focal
            v = (rows + 0.5 - height / 2) / focal
            rays = np.stack([u, -v, -np.ones_like(u)], axis=-1).reshape(-1, 3)  # cameras look along -z
            rays = rays / np.linalg.norm(rays, axis=1, keepdims=True)
            rays = rays @ data.cam_xmat[cid].reshape(3, 3).T
            origin = data.cam_xpos[cid].copy()
            in_crop = _rays_hit_box(origin, rays, CROP_LOW, CROP_HIGH)  # other rays never matter
            rays = np.ascontiguousarray(rays[in_crop])
            background = np.flatnonzero(stride[in_crop])
            # the arena is static: its depth along the background rays is cast once
            bg_geom, bg_dist = _cast(model, data, origin, rays[background], arena_only, normals=False)[:2]
            slot = np.full(len(rays), -1)
            slot[background] = np.arange(len(background))
            self._cameras.append(_Camera(origin, rays, np.ascontiguousarray(rays[background]), slot,
                                         (bg_geom >= 0) & (bg_dist >= 0), bg_dist))  # fmt: skip
        self._groups = np.array(VISIBLE_TO_CAMERAS, dtype=np.uint8)
        # Without noise the background differs from the static arena cast only where the
        # object hides it, so its voxelisation is prepared once: per observation the hidden
        # points are dropped and the voxel means re-summed (same points, same order: the
        # same result as voxelising from scratch).
        points, self._static_offsets = [], []
        for cam in self._cameras:
            self._static_offsets.append(sum(len(p) for p in points))
            points.append(cam.origin + cam.background_rays * cam.background_dist[:, None])
        points = np.concatenate(points)
        usable = np.concatenate([c.background_hit for c in self._cameras]) & _inside_crop(points)
        voxel_of = np.full(len(points), -1)
        voxel_of[usable] = _voxel_index(points[usable], BACKGROUND_VOXEL)
        self._static_points, self._static_usable, self._static_voxel = points, usable, voxel_of

    def cast(self, model: mujoco.MjModel, data: mujoco.MjData, object_geom: int, rng: np.random.Generator,
             noise: DepthNoise = DepthNoise(), hidden: np.ndarray | None = None):  # fmt: skip
        """Cast the rays of every camera (after ``mj_forward``).

        Args:
            hidden: optional (all cameras' background rays,) bool, set True where the
                object hides the static arena; then no background points are returned.

        Returns:
            (object points (K, 3) m, their unit normals (K, 3) facing the camera,
            background points (L, 3) m), before cropping and downsampling.
        """
        centre = data.geom_xpos[object_geom]
        frame = data.geom_xmat[object_geom].reshape(3, 3)
        box_centre, box_half = model.geom_aabb[object_geom, :3], model.geom_aabb[object_geom, 3:] + 1e-4
        radius = mesh_radius(model, object_geom) + 1e-4
        obj_points, obj_normals, background = [], [], []
        for k, cam in enumerate(self._cameras):
            near = np.flatnonzero(_rays_pass_sphere(cam.origin, cam.rays, centre, radius))
            # then the mesh's bounding box, in the geom frame (tighter for long objects)
            local_origin = (cam.origin - centre) @ frame - box_centre
            near = near[_rays_hit_box(local_origin, cam.rays[near] @ frame, -box_half, box_half)]
            rays = cam.rays[near]
            geom, dist, normal = _cast(model, data, cam.origin, rays, self._groups, normals=True)
            hit = (geom >= 0) & (dist >= 0)
            on_object = hit & (geom == object_geom)
            slots = cam.slot[near]
            mine = slots >= 0
            if hidden is not None:  # the caller re-uses the static arena's voxels
                hidden[self._static_offsets[k] + slots[mine & on_object]] = True
            else:
                # background rays near the object take this cast's result (the object may
                # hide the arena there); all others keep the static arena depth
                bg_hit, bg_dist = cam.background_hit.copy(), cam.background_dist.copy()
                bg_hit[slots[mine]] = hit[mine] & ~on_object[mine]
                bg_dist[slots[mine]] = dist[mine]
            dist, keep = _noisy(dist, on_object, noise, rng)
            normal = normal[keep]
            flip = np.einsum("ij,ij->i", normal, rays[keep]) > 0  # normals face the camera
            normal[flip] *= -1.0
            obj_points.append(cam.origin + rays[keep] * dist[keep, None])
            obj_normals.append(normal)
            if hidden is None:
                bg_dist, bg_keep = _noisy(bg_dist, bg_hit, noise, rng)
                background.append(cam.origin + cam.background_rays[bg_keep] * bg_dist[bg_keep, None])
        background = np.concatenate(background) if background else np.zeros((0, 3))
        return np.concatenate(obj_points), np.concatenate(obj_normals), background

    def point_cloud(self, model, data, object_geom: int, rng: np.random.Generator,
                    noise: DepthNoise = DepthNoise()) -> PointCloud:  # fmt: skip
        """Cast, crop to the bin, segment and voxel-downsample."""
        if noise.active:
            obj, obj_normals, background = self.cast(model, data, object_geom, rng, noise)
            background, _ = voxel_downsample(background[_inside_crop(background)], BACKGROUND_VOXEL)
        else:
            hidden = np.zeros(len(self._static_points), dtype=bool)
            obj, obj_normals, _ = self.cast(model, data, object_geom, rng, noise, hidden=hidden)
            keep = self._static_usable & ~hidden
            sums, counts = _voxel_sums(self._static_points[keep], self._static_voxel[keep])
            background = sums / counts[:, None]
        keep = _inside_crop(obj)
        obj, obj_normals = voxel_downsample(obj[keep], OBJECT_VOXEL, obj_normals[keep])
        return PointCloud(obj, obj_normals, background)


@dataclass(frozen=True)
class _Camera:
    """One camera's precomputed rays (those that can reach the crop box), world frame."""

    origin: np.ndarray  # (3,) m
    rays: np.ndarray  # (R, 3) unit directions
    background_rays: np.ndarray  # (B, 3) the rays of the background (strided) pixels
    slot: np.ndarray  # (R,) position of each ray among the background rays, or -1
    background_hit: np.ndarray  # (B,) the static arena cast: did the ray hit
    background_dist: np.ndarray  # (B,) and at what depth, m


def _cast(model, data, origin, rays, groups, normals: bool):
    """mj_multiRay over (n, 3) rays: (geom ids (n,), depths (n,), normals (n, 3) or None)."""
    n = len(rays)
    geom = np.empty(n, dtype=np.int32)
    dist = np.empty(n, dtype=np.float64)
    normal = np.empty(3 * n, dtype=np.float64) if normals else None
    if n:
        mujoco.mj_multiRay(model, data, origin, np.ascontiguousarray(rays).ravel(), groups, 1, -1, geom, dist,
                           normal, n, MAX_RAY_DISTANCE)  # fmt: skip
    return geom, dist, (normal.reshape(n, 3) if normals else None)


def _noisy(dist: np.ndarray, hit: np.ndarray, noise: DepthNoise, rng: np.random.Generator):
    """Apply the depth-noise model: (noisy depths, rays that still return a depth)."""
    if not noise.active:
        return dist, hit
    n = len(dist)
    std = noise.depth_std + noise.depth_std_per_m * np.maximum(dist, 0.0)
    return dist + rng.normal(size=n) * std, hit & (rng.random(n) >= noise.dropout)


def mesh_radius(model: mujoco.MjModel, geom: int) -> float:
    """Radius of the smallest sphere about a mesh geom's frame that holds its vertices, m."""
    mesh = model.geom_dataid[geom]
    start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
    return float(np.sqrt((model.mesh_vert[start : start + count] ** 2).sum(axis=1).max()))


def _inside_crop(points: np.ndarray) -> np.ndarray:
    return np.all((points >= CROP_LOW) & (points <= CROP_HIGH), axis=1)


def _rays_hit_box(origin: np.ndarray, rays: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """(N,) whether each unit ray from ``origin`` meets the axis-aligned box (slab test)."""
    # a zero component becomes a tiny one: its slab is then (-huge, +huge) or empty, as it should
    inv = 1.0 / np.where(rays == 0.0, 1e-300, rays)
    t0, t1 = (low - origin) * inv, (high - origin) * inv
    t_near = np.minimum(t0, t1).max(axis=1)
    t_far = np.maximum(t0, t1).min(axis=1)
    return (t_far >= np.maximum(t_near, 0.0)) & (t_far <= MAX_RAY_DISTANCE)


def _rays_pass_sphere(origin: np.ndarray, rays: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    """(N,) whether each unit ray from ``origin`` passes within ``radius`` of ``centre``."""
    offset = centre - origin
    along = rays @ offset
    closest = np.sum(offset * offset) - along * along
    return (closest <= radius * radius) & (along >= -radius)


def _voxel_index(points: np.ndarray, voxel: float) -> np.ndarray:
    """(N,) the number of each point's voxel, voxels numbered in increasing order of their
    integer coordinates (x, y, z)."""
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    cells = np.floor(points / voxel).astype(np.int64)
    cells -= cells.min(axis=0)
    span = cells.max(axis=0) + 1
    keys = (cells[:, 0] * span[1] + cells[:, 1]) * span[2] + cells[:, 2]  # one int per voxel
    return np.unique(keys, return_inverse=True)[1].ravel()


def _voxel_sums(values: np.ndarray, voxel_of: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per occupied voxel (in voxel order): the sum (V, 3) of ``values`` and the count (V,)."""
    if len(values) == 0:
        return values.reshape(0, 3), np.zeros(0, dtype=np.int64)
    counts = np.bincount(voxel_of)
    occupied = np.flatnonzero(counts)
    sums = np.stack([np.bincount(voxel_of, weights=values[:, i])[occupied] for i in range(3)], axis=1)
    return sums, counts[occupied]


def voxel_downsample(points: np.ndarray, voxel: float, normals: np.ndarray | None = None):
    """One point per occupied voxel (the mean of its points; normals averaged and
    re-normalised), voxels in increasing order of their integer coordinates (x, y, z).

    Args:
        points: (N, 3), m. voxel: edge length, m. normals: optional (N, 3).
    Returns:
        (points (V, 3), normals (V, 3) or None).
    """
    if len(points) == 0:
        return points.reshape(0, 3), None if normals is None else normals.reshape(0, 3)
    voxel_of = _voxel_index(points, voxel)
    sums, counts = _voxel_sums(points, voxel_of)
    means = sums / counts[:, None]
    if normals is None:
        return means, None
    nsum, _ = _voxel_sums(normals, voxel_of)
    norm = np.linalg.norm(nsum, axis=1, keepdims=True)
    return means, nsum / np.where(norm > 0, norm, 1.0)


def resample(count: int, target: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of exactly ``target`` of ``count`` items: a random subset without
    replacement, or all of them padded by random repetition when there are too few."""
    if count <= 0:
        raise ObservationError("no point to resample")
    if count >= target:
        return rng.choice(count, size=target, replace=False)
    return np.concatenate([np.arange(count), rng.choice(count, size=target - count, replace=True)])
