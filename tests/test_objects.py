"""The object library's promises: the benchmark's structure, sound geometry, stable goals."""

from __future__ import annotations

import collections

import mujoco
import numpy as np
import pytest
import trimesh
from dm_control import mjcf

from nonprehensile_gym.constants import OBJECT_SIZE, SPLITS
from nonprehensile_gym.objects import load_object_set
from nonprehensile_gym.objects.mjcf import object_fragment
from nonprehensile_gym.objects.procedural import BENCHMARK_COUNTS
from nonprehensile_gym.objects.stable_poses import floor_scene, stays_at_rest

HULL_VOLUME_BAND = {"procedural44": (0.9, 1.6), "housekeep44": (0.85, 2.1)}
"""Sum of part volumes / visual volume. Below 1: hull simplification shaved the surface
(CoACD's vertex limit); above 1: parts overlap or bridge a cavity. procedural44 is
decomposed by us (128 vertices a hull); housekeep44 keeps the hulls it came with (64
vertices a hull, and on its thinnest pots the 32-hull cap leaves hulls bridging part of the
cavity: ratios up to 2.0)."""

MIN_SURFACE_COVERAGE = {"procedural44": 0.97, "housekeep44": 0.88}
"""Share of the visual surface sample within 2 mm of a collision part (same reasons)."""

HOLLOW_CATEGORIES = ("cup", "mug", "bowl", "tape")


def test_benchmark_structure(object_set):
    """44 objects: 32 train in 18 categories, 7 unseen instances, 5 unseen categories."""
    names = object_set.names()
    assert len(names) == 44 and len(set(names)) == 44
    for split in SPLITS:
        counts = collections.Counter(object_set[n].category for n in object_set.names(split))
        assert counts == BENCHMARK_COUNTS[split], split
    assert len(object_set.categories("train")) == 18
    # an unseen instance belongs to a train category; an unseen category to none
    train = set(object_set.categories("train"))
    assert set(object_set.categories("unseen_instance")) <= train
    assert not set(object_set.categories("unseen_category")) & train


@pytest.mark.slow
def test_meshes_are_sound(object_set):
    """Watertight visual meshes, convex parts that cover them, several parts when hollow."""
    for asset in object_set:
        visual = trimesh.load(asset.visual_path, force="mesh")
        assert visual.is_watertight, asset.name
        assert max(visual.extents) == pytest.approx(OBJECT_SIZE, rel=1e-6), asset.name
        assert np.allclose(visual.center_mass, 0.0, atol=1e-6), asset.name
        parts = [trimesh.load(p, force="mesh") for p in asset.collision_paths]
        for part in parts:
            assert part.is_convex and part.volume > 0, (asset.name, part)
        ratio = sum(p.volume for p in parts) / visual.volume
        low, high = HULL_VOLUME_BAND[object_set.name]
        assert low <= ratio <= high, (asset.name, ratio)
        assert asset.metadata["collision"]["surface_coverage"] >= MIN_SURFACE_COVERAGE[object_set.name], asset.name
        if asset.category in HOLLOW_CATEGORIES:
            assert len(parts) > 1, asset.name
        points = asset.surface_points
        assert points.shape == (1024, 3) and points.dtype == np.float32
        assert np.abs(visual.nearest.signed_distance(points[:64])).max() < 1e-5, asset.name


@pytest.mark.slow
def test_objects_compile_and_rest_in_their_stable_poses(object_set):
    """An object placed in each stored stable pose moves < 2 mm and < 2 deg in 1 s."""
    for asset in object_set:
        assert asset.stable_poses, asset.name
        assert sum(p.probability for p in asset.stable_poses) == pytest.approx(1.0, abs=1e-4)
        physics = mjcf.Physics.from_mjcf_model(floor_scene(asset, 1))
        model, data = physics.model.ptr, physics.data.ptr
        assert model.ngeom == 1 + len(asset.collision_paths)
        for pose in asset.stable_poses:
            assert stays_at_rest(model, data, np.asarray(pose.quat), pose.height, 1.0, 2e-3, np.deg2rad(2.0)), (
                asset.name,
                pose,
            )


def test_fragment_has_exact_mass_and_scales(procedural44):
    asset = procedural44["mug_00"]
    half_sizes = []
    for scale in (0.8, 1.2):
        physics = mjcf.Physics.from_mjcf_model(object_fragment(asset, scale=scale, density=50.0))
        mass = physics.model.body_mass[1]
        assert mass == pytest.approx(50.0 * asset.mass_properties.volume * scale**3, rel=1e-9)
        aabb = physics.model.geom_aabb  # (ngeom, 6): centre, half-size in geom frames
        assert aabb.shape[0] == len(asset.collision_paths) + 1
        half_sizes.append(aabb[:, 3:])
    # every part (and the visual mesh) is scaled: its extent grows by 1.2 / 0.8
    np.testing.assert_allclose(half_sizes[1], 1.5 * half_sizes[0], rtol=1e-6)
    with pytest.raises(ValueError, match="scale"):
        object_fragment(asset, scale=0.0)


def test_benchmark_density_gives_gram_scale_masses(procedural44):
    """Density 50 kg/m^3 gives objects of about a gram to a few tens of grams."""
    masses = [50.0 * a.mass_properties.volume * 1000 for a in procedural44]
    assert 0.5 < min(masses) and max(masses) < 60.0


def test_unknown_names_and_splits_list_the_valid_ones(procedural44):
    with pytest.raises(KeyError, match="mug_00"):
        procedural44["mug_99"]
    with pytest.raises(ValueError, match="unseen_instance"):
        procedural44.names(split="test")
    with pytest.raises(ValueError, match="rubiks_cube"):
        procedural44.names(category="spoon")
    with pytest.raises(ValueError, match="procedural44"):
        load_object_set("no_such_set")


def test_sets_load_by_path_and_by_search_path(procedural44, tmp_path, monkeypatch):
    by_path = load_object_set(procedural44.root)
    assert by_path.names() == procedural44.names()
    link = tmp_path / "copy44"
    link.symlink_to(procedural44.root, target_is_directory=True)
    monkeypatch.setenv("NONPREHENSILE_GYM_OBJECT_SETS", str(tmp_path))
    assert load_object_set("copy44").root == link


def test_stable_pose_heights_match_geometry(procedural44):
    """A resting object's lowest surface point touches the floor (within contact softness)."""
    for asset in procedural44:
        visual = trimesh.load(asset.visual_path, force="mesh")
        for pose in asset.stable_poses[:3]:
            rot = np.empty(9)
            mujoco.mju_quat2Mat(rot, np.asarray(pose.quat))
            lowest = (visual.vertices @ rot.reshape(3, 3).T)[:, 2].min() + pose.height
            assert abs(lowest) < 2e-3, (asset.name, pose, lowest)
