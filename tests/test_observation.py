"""The observation's promises: ray-cast point clouds that a full cast would give, exact
counts, downsampling that does what it says."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from nonprehensile_gym.env import PoseAlign6DEnv
from nonprehensile_gym.observation import (
    CROP_HIGH,
    CROP_LOW,
    DepthNoise,
    ObservationError,
    resample,
    voxel_downsample,
)


@pytest.mark.parametrize("name", ["mug_00", "bottle_00", "lego_block_00"])
def test_pruned_cast_finds_exactly_the_object_points_of_a_full_cast(name):
    """Every pixel of every camera cast, brute force, gives the same object points as the
    environment's cast (which skips rays that cannot meet the object)."""
    env = PoseAlign6DEnv(objects=[name], camera_resolution=(64, 80))
    env.reset(seed=2)
    task = env.task
    model, data = task.physics.model.ptr, task.physics.data.ptr
    geom = task.physics.visual_geom
    obj, _, _ = task.cameras.cast(model, data, geom, np.random.default_rng(0))
    brute = []
    groups = np.array(task.cameras._groups)
    for cid in task.cameras.camera_ids:
        h, w = task.cameras.resolution
        focal = (h / 2) / np.tan(np.deg2rad(model.cam_fovy[cid]) / 2)
        cols, rows = np.meshgrid(np.arange(w), np.arange(h))
        rays = np.stack([(cols + 0.5 - w / 2) / focal, -(rows + 0.5 - h / 2) / focal, -np.ones((h, w))], -1)
        rays = rays.reshape(-1, 3)
        rays = (rays / np.linalg.norm(rays, axis=1, keepdims=True)) @ data.cam_xmat[cid].reshape(3, 3).T
        n = len(rays)
        ids, dist = np.empty(n, np.int32), np.empty(n)
        mujoco.mj_multiRay(model, data, data.cam_xpos[cid], rays.ravel(), groups, 1, -1, ids, dist, None, n, 5.0)
        on = ids == geom
        brute.append(data.cam_xpos[cid] + rays[on] * dist[on, None])
    brute = np.concatenate(brute)
    assert len(obj) == len(brute) > 50
    assert np.allclose(np.sort(obj, axis=0), np.sort(brute, axis=0), atol=1e-12)


def test_points_are_cropped_to_the_bin_and_normals_face_out():
    env = PoseAlign6DEnv(split="all")
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        assert np.all(obs["points"] >= CROP_LOW.astype(np.float32)) and np.all(obs["points"] <= CROP_HIGH.astype(np.float32))
        # outward normals: the object's centre lies behind the surface at (nearly) every point
        task = env.task
        points, normals = obs["points"][:400], task.episode.object_normals
        inward = task.physics.object_position() - points
        assert np.mean(np.einsum("ij,ij->i", inward, normals) < 0) > 0.8


def test_voxel_downsample_keeps_one_mean_per_voxel():
    points = np.array([[0.001, 0.001, 0.001], [0.003, 0.003, 0.003], [0.012, 0.0, 0.0]])
    normals = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    out, out_normals = voxel_downsample(points, 0.01, normals)
    assert np.allclose(out, [[0.002, 0.002, 0.002], [0.012, 0.0, 0.0]])
    assert np.allclose(out_normals[0], [np.sqrt(0.5), np.sqrt(0.5), 0]) and np.allclose(out_normals[1], [0, 0, 1])
    empty, none = voxel_downsample(np.zeros((0, 3)), 0.01)
    assert empty.shape == (0, 3) and none is None


def test_resample_gives_exact_counts():
    rng = np.random.default_rng(0)
    subset = resample(1000, 400, rng)
    assert len(subset) == 400 and len(set(subset.tolist())) == 400
    padded = resample(150, 400, rng)
    assert len(padded) == 400 and set(padded.tolist()) == set(range(150))
    with pytest.raises(ObservationError):
        resample(0, 400, rng)


def test_depth_noise_moves_points_and_drops_some():
    clean = PoseAlign6DEnv(objects=["can_00"])
    noisy = PoseAlign6DEnv(objects=["can_00"], depth_noise=DepthNoise(depth_std=0.003, dropout=0.3))
    a, _ = clean.reset(seed=0)
    b, _ = noisy.reset(seed=0)
    model, data = clean.task.physics.model.ptr, clean.task.physics.data.ptr
    geom = clean.task.physics.visual_geom
    raw_clean = clean.task.cameras.cast(model, data, geom, np.random.default_rng(0))[0]
    raw_noisy = noisy.task.cameras.cast(model, data, geom, np.random.default_rng(0), noisy.task.depth_noise)[0]
    assert 0.6 * len(raw_clean) < len(raw_noisy) < 0.8 * len(raw_clean)
    assert not np.array_equal(a["points"], b["points"])
    # without dropout every ray still returns, moved along itself by N(0, depth_std^2): the RMS
    # displacement is depth_std (rays are unit vectors): depth_std acts, at its scale
    moved = clean.task.cameras.cast(model, data, geom, np.random.default_rng(0), DepthNoise(depth_std=0.003))[0]
    assert moved.shape == raw_clean.shape and len(raw_clean) > 500
    shift = np.linalg.norm(moved - raw_clean, axis=1)
    assert 0.9 * 0.003 < np.sqrt(np.mean(shift**2)) < 1.1 * 0.003
    with pytest.raises(ValueError, match="depth_std"):
        DepthNoise(depth_std=-1.0)


def test_the_prepared_background_equals_voxelising_the_cast_from_scratch():
    """Without noise the background voxels come from a once-per-scene cast of the static
    arena minus what the object hides: bit for bit what a fresh cast gives."""
    from nonprehensile_gym.observation import BACKGROUND_VOXEL, _inside_crop

    env = PoseAlign6DEnv(split="all")
    for seed in range(4):
        env.reset(seed=seed)
        task = env.task
        model, data = task.physics.model.ptr, task.physics.data.ptr
        geom = task.physics.visual_geom
        prepared = task.cameras.point_cloud(model, data, geom, np.random.default_rng(0)).background_points
        _, _, fresh = task.cameras.cast(model, data, geom, np.random.default_rng(0))
        scratch, _ = voxel_downsample(fresh[_inside_crop(fresh)], BACKGROUND_VOXEL)
        assert np.array_equal(prepared, scratch) and len(scratch) > 400
