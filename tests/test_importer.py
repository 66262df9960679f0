"""The importer's promises: a folder of meshes + manifest becomes an object set in the
project's format, re-using given hulls or running CoACD, with provenance and licence kept."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from dm_control import mjcf

from nonprehensile_gym.constants import OBJECT_SIZE
from nonprehensile_gym.objects import load_object_set
from nonprehensile_gym.objects.importer import import_set, make_watertight, read_manifest
from nonprehensile_gym.objects.stable_poses import DropSettings, floor_scene, stays_at_rest

QUICK_DROPS = DropSettings(drops=16)


def _manifest(src):
    return {e["name"]: e for e in read_manifest(src)}


def _assert_rests(asset):
    physics = mjcf.Physics.from_mjcf_model(floor_scene(asset, 1))
    model, data = physics.model.ptr, physics.data.ptr
    for pose in asset.stable_poses:
        assert stays_at_rest(model, data, np.asarray(pose.quat), pose.height, 1.0, 2e-3, np.deg2rad(2.0))


@pytest.mark.slow
def test_import_reuses_precomputed_hulls(housekeep_source, tmp_path):
    manifest = _manifest(housekeep_source)
    # the two objects with the fewest hulls (fast), fixed by name for reproducibility
    names = sorted(manifest, key=lambda n: (manifest[n]["collision"]["hulls"], n))[:2]
    import_set(housekeep_source, tmp_path / "hk2", names=names, drops=QUICK_DROPS, progress=False)
    objects = load_object_set(tmp_path / "hk2")
    assert objects.names() == [n for n in manifest if n in names]
    assert (tmp_path / "hk2" / "ATTRIBUTION.md").read_bytes() == (housekeep_source / "ATTRIBUTION.md").read_bytes()
    for name in names:
        asset, entry = objects[name], manifest[name]
        assert (asset.category, asset.split) == (entry["category"], entry["split"])
        assert asset.metadata["source"]["license"] == entry["license"]
        assert asset.metadata["collision"]["precomputed"] is True
        assert asset.metadata["collision"]["params"] == entry["collision"]["params"]
        visual = trimesh.load(asset.visual_path, force="mesh")
        assert visual.is_watertight and max(visual.extents) == pytest.approx(OBJECT_SIZE, rel=1e-6)
        # the stored parts are the given hulls under the same uniform scaling
        factor = asset.metadata["scale_normalisation"]["factor"]
        given = sorted((housekeep_source / entry["collision"]["dir"]).glob("*.stl"))
        assert len(asset.collision_paths) == entry["collision"]["hulls"] == len(given)
        for stored, source in zip(asset.collision_paths, given):
            v_stored = trimesh.load(stored, force="mesh").volume
            v_source = trimesh.load(source, force="mesh").convex_hull.volume
            assert v_stored == pytest.approx(v_source * factor**3, rel=1e-5)
        _assert_rests(asset)


@pytest.mark.slow
def test_import_runs_coacd_when_hulls_are_not_used(housekeep_source, tmp_path):
    manifest = _manifest(housekeep_source)
    watertight = [n for n, e in manifest.items() if e.get("watertight", True)]
    small = min(watertight, key=lambda n: (manifest[n]["faces"], n))
    import_set(housekeep_source, tmp_path / "hk1", names=[small], use_hulls=False, drops=QUICK_DROPS,
               progress=False)  # fmt: skip
    asset = load_object_set(tmp_path / "hk1")[small]
    record = asset.metadata["collision"]
    assert record["precomputed"] is False and record["tool"].startswith("coacd ")
    assert record["part_count"] == len(asset.collision_paths) >= 1
    for path in asset.collision_paths:
        assert trimesh.load(path, force="mesh").is_convex
    _assert_rests(asset)


def test_import_rejects_unknown_objects(housekeep_source, tmp_path):
    with pytest.raises(ValueError, match="valid"):
        import_set(housekeep_source, tmp_path / "x", names=["no_such_object"], progress=False)


def test_bad_manifests_are_refused_naming_the_problem(tmp_path):
    """Needs no source set: a manifest with a bad split, one with a missing field, and none."""
    for name, entry, message in [
        ("split", {"name": "a", "category": "cup", "split": "test"}, "unseen_instance"),
        ("field", {"name": "a", "split": "train"}, "lacks"),
    ]:
        bad = tmp_path / name
        bad.mkdir()
        (bad / "manifest.json").write_text(json.dumps([entry]))
        with pytest.raises(ValueError, match=message):
            read_manifest(bad)
    with pytest.raises(FileNotFoundError, match="manifest.json"):
        read_manifest(tmp_path)


def test_scanned_soups_of_pieces_are_repaired_into_watertight_solids(housekeep_source):
    """Some scans are soups of closed convex pieces (not watertight as one mesh): the
    importer unites them into a closed solid of (almost) the same volume."""
    manifest = read_manifest(housekeep_source)
    soups = [e["name"] for e in manifest if not e.get("watertight", True)]
    if not soups:
        pytest.skip("no open mesh in this source set")
    name = min(soups, key=lambda n: (next(e["faces"] for e in manifest if e["name"] == n), n))
    mesh = trimesh.load(housekeep_source / "meshes" / f"{name}.stl", force="mesh")
    assert not mesh.is_watertight
    repaired, record = make_watertight(mesh)
    assert repaired.is_watertight
    assert 1.0 <= record["volume_ratio"] < 1.06, record
    closed = [p for p in mesh.split(only_watertight=False) if p.is_watertight]
    assert repaired.volume == pytest.approx(record["volume_ratio"] * sum(p.volume for p in closed), rel=1e-5)


def test_open_meshes_that_are_not_soups_of_convex_pieces_are_refused():
    """A hull would fill the inner corner of an open L-shaped solid: no silent repair."""
    bar = trimesh.creation.box((2, 1, 1))
    leg = trimesh.creation.box((1, 2, 1))
    leg.apply_translation((-0.5, 0.5, 0))
    l_shape = trimesh.boolean.union([bar, leg], engine="manifold")
    open_l = trimesh.Trimesh(l_shape.vertices, l_shape.faces[:-1])
    assert not open_l.is_watertight
    with pytest.raises(ValueError, match="not convex|closed pieces"):
        make_watertight(open_l)
    closed, record = make_watertight(bar)
    assert closed is bar and record is None
