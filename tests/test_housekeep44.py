"""The housekeep44 build's promises: the committed object list is the HACMan benchmark's, and the
build turns public mesh files into a source folder that the importer takes (decimated meshes, CoACD
hulls, provenance), read at the pinned commit when the source is a git clone."""

from __future__ import annotations

import collections
import json
import shutil
import subprocess

import pytest
import trimesh

from nonprehensile_gym.objects import load_object_set
from nonprehensile_gym.objects.housekeep44 import (
    HACMAN_COMMIT,
    HACMAN_MESHES,
    HACMAN_REPO,
    HULL_PARAMS,
    MAX_FACES,
    OBJECTS,
    ScannedObject,
    SourceTree,
    build_object,
    build_source,
    drop_duplicate_face_pairs,
    select,
)
from nonprehensile_gym.objects.importer import import_set, read_manifest
from nonprehensile_gym.objects.stable_poses import DropSettings


def test_the_object_list_has_the_structure_of_the_hacman_benchmark(procedural44):
    """32 train objects in 18 categories, 7 unseen instances of train categories, 5 objects of 5 unseen
    categories: class for class the structure that procedural44 has too."""
    names = [o.name for o in OBJECTS]
    assert len(names) == len(set(names)) == 44
    by_split = collections.Counter(o.split for o in OBJECTS)
    assert by_split == {"train": 32, "unseen_instance": 7, "unseen_category": 5}
    train = {o.category for o in OBJECTS if o.split == "train"}
    assert len(train) == 18
    assert all(o.category in train for o in OBJECTS if o.split == "unseen_instance")
    assert not any(o.category in train for o in OBJECTS if o.split == "unseen_category")
    ours = collections.Counter((o.split, o.category) for o in OBJECTS)
    procedural = collections.Counter((procedural44[n].split, procedural44[n].category) for n in procedural44.names("all"))
    assert ours == procedural
    assert {o.dataset for o in OBJECTS} == {"GoogleScannedObjects", "YCB", "ReplicaCAD"}
    assert sum(o.source == "hacmanpp" for o in OBJECTS) == 10
    assert sum(o.replaces_hacman_object is not None for o in OBJECTS) == 3


def test_the_object_list_matches_a_built_source_folder(housekeep_source):
    manifest = {e["name"]: e for e in read_manifest(housekeep_source)}
    assert list(manifest) == [o.name for o in OBJECTS]
    for o in OBJECTS:
        e = manifest[o.name]
        assert (e["category"], e["split"], e["dataset"], e["original_id"], e["license"]) == (
            o.category, o.split, o.dataset, o.original_id, "CC-BY-4.0")  # fmt: skip
        assert e["replaces_hacman_object"] == o.replaces_hacman_object
        assert e["origin"]["path"] == o.origin_path
        assert e["collision"]["params"] == HULL_PARAMS.record()["params"]


def test_unknown_object_names_are_refused_with_the_valid_ones():
    with pytest.raises(ValueError, match="valid"):
        select(["no_such_object"])
    assert [o.name for o in select(["marker_040_large_marker_M"])] == ["marker_040_large_marker_M"]


def test_duplicate_face_pairs_are_dropped_both_copies():
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    doubled = trimesh.Trimesh(box.vertices, list(box.faces) + [box.faces[0][::-1]], process=False)
    cleaned, dropped = drop_duplicate_face_pairs(doubled)
    assert dropped == 2 and len(cleaned.faces) == len(box.faces) - 1
    same, none = drop_duplicate_face_pairs(box)
    assert same is box and none == 0


def _fake_hacman(root, name, subdivisions=5):
    """A folder shaped like HACMan's repository with one made-up mesh (an ellipsoid of 20480
    triangles, in metres) at ``name``'s path."""
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=0.05)
    mesh.apply_scale((1.0, 0.7, 1.6))
    path = root / HACMAN_MESHES / f"{name}.stl"
    path.parent.mkdir(parents=True)
    path.write_bytes(mesh.export(file_type="stl"))
    return mesh


@pytest.mark.slow
def test_a_build_decimates_decomposes_and_imports(tmp_path):
    pytest.importorskip("fast_simplification", reason="decimation needs it: pip install fast-simplification")
    name = "bottle_021_bleach_cleanser_M"
    full = _fake_hacman(tmp_path / "hacman", name)
    assert len(full.faces) > MAX_FACES
    (entry,) = build_source(tmp_path / "hacman", tmp_path / "source", names=[name], progress=False)
    assert json.loads((tmp_path / "source" / "manifest.json").read_text()) == [entry]
    assert "CC BY 4.0" in (tmp_path / "source" / "ATTRIBUTION.md").read_text()
    mesh = trimesh.load(tmp_path / "source" / "meshes" / f"{name}.stl", force="mesh")
    assert entry["faces"] == len(mesh.faces) <= MAX_FACES and entry["watertight"] and mesh.is_watertight
    assert entry["origin"]["full_faces"] == len(full.faces)
    assert entry["origin"]["commit"] is None  # a plain folder: its version is not known
    assert entry["origin"]["path"] == f"{HACMAN_MESHES}/{name}.stl"
    assert entry["collision"]["params"] == HULL_PARAMS.record()["params"]
    hulls = sorted((tmp_path / "source" / entry["collision"]["dir"]).glob("*.stl"))
    assert len(hulls) == entry["collision"]["hulls"] >= 1
    assert all(trimesh.load(p, force="mesh").is_convex for p in hulls)
    import_set(tmp_path / "source", tmp_path / "set", drops=DropSettings(drops=16), progress=False)
    asset = load_object_set(tmp_path / "set")[name]
    assert (asset.category, asset.split) == ("bottle", "train")
    assert asset.metadata["collision"]["precomputed"] is True
    assert asset.metadata["source"]["dataset"] == "YCB"


def test_an_object_whose_mesh_is_only_in_hacmanpp_names_the_flag(tmp_path):
    (tmp_path / "hacman").mkdir()
    hacman = SourceTree(tmp_path / "hacman", HACMAN_REPO, HACMAN_COMMIT, tmp_path / "cache")
    (obj,) = select(["lego_block_073-b_lego_duplo_M"])
    with pytest.raises(FileNotFoundError, match="--hacmanpp"):
        build_object(obj, hacman, None, tmp_path / "source")


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_a_git_clone_is_read_at_the_pinned_commit_not_as_its_work_tree(tmp_path):
    repo = tmp_path / "repo"
    repo.mkdir()

    def git(*args):
        return subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True, text=True).stdout

    git("init", "-q")
    (repo / "mesh.stl").write_text("committed")
    git("add", "mesh.stl")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "one")
    commit = git("rev-parse", "HEAD").strip()
    (repo / "mesh.stl").write_text("edited since")
    tree = SourceTree(repo, "owner/repo", commit, tmp_path / "cache")
    assert tree.verified_commit == commit and tree.read("mesh.stl") == b"committed"
    with pytest.raises(FileNotFoundError, match="no file"):
        tree.read("missing.stl")
    with pytest.raises(ValueError, match="git -C .* fetch origin"):
        SourceTree(repo, "owner/repo", "0" * 40, tmp_path / "cache")


def test_the_original_id_is_the_name_without_hacmans_prefix_and_size():
    assert ScannedObject("cup_frl_apartment_cup_05_M", "mug", "train", "ReplicaCAD", "hacman").original_id == (
        "frl_apartment_cup_05")  # fmt: skip
    (marker,) = select(["marker_040_large_marker_M"])
    assert marker.original_id == "040_large_marker"
