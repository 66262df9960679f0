"""Importing a folder of meshes with a manifest (e.g. the scanned housekeep44 set).

Source layout (that of ``housekeep44``)::

    SRC/
      manifest.json         [{name, category, split, license?, dataset?, ...}, ...]
      ATTRIBUTION.md        copied verbatim into the imported set (optional)
      meshes/<name>.stl     watertight mesh (.stl, .obj, .ply, .off), metres or any unit
      collision/<name>/*.stl   precomputed convex hulls (optional; CoACD runs otherwise)

Every manifest field other than name/category/split is kept as the object's ``source``.
The imported set is written in the project's format; it is data derived from the source
meshes and carries their licence, so keep it out of git.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import manifold3d as mf
import numpy as np
import trimesh

from nonprehensile_gym.constants import SPLITS
from nonprehensile_gym.objects.build import BuildReport, build_object, write_json
from nonprehensile_gym.objects.decompose import CoacdParams, convex_part
from nonprehensile_gym.objects.library import FORMAT_VERSION
from nonprehensile_gym.objects.parallel import run_jobs
from nonprehensile_gym.objects.stable_poses import DropSettings

MESH_SUFFIXES = (".stl", ".obj", ".ply", ".off")


def read_manifest(src: Path) -> list[dict]:
    """The manifest's entries, validated.

    Raises:
        FileNotFoundError: no manifest.json in ``src``.
        ValueError: an entry lacks name/category/split or has an unknown split.
    """
    path = src / "manifest.json"
    if not path.is_file():
        raise FileNotFoundError(f"src: {src} has no manifest.json")
    entries = json.loads(path.read_text(encoding="utf-8"))
    for e in entries:
        missing = [k for k in ("name", "category", "split") if k not in e]
        if missing:
            raise ValueError(f"manifest: entry {e.get('name', e)!r} lacks {missing}")
        if e["split"] not in SPLITS:
            raise ValueError(f"manifest: {e['name']}: split {e['split']!r}; valid: {list(SPLITS)}")
    return entries


def _find_mesh(src: Path, name: str) -> Path:
    for suffix in MESH_SUFFIXES:
        path = src / "meshes" / f"{name}{suffix}"
        if path.is_file():
            return path
    raise FileNotFoundError(f"{name}: no mesh in {src / 'meshes'} with a suffix in {MESH_SUFFIXES}")


REPAIR_INFLATION = 2e-3
"""Pieces of a mesh soup are grown by this fraction of the mesh's longest side before
their union, so that pieces that only touch (coplanar faces) fuse into one solid."""


HULL_FILL_TOLERANCE = 0.01
"""Replacing the pieces by their hulls may add at most 1% to the total volume."""


def make_watertight(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, dict | None]:
    """Return a watertight version of ``mesh`` and a record of the repair (None if none).

    Some scanned meshes are soups of closed convex pieces (HACMan++ shipped the largest
    scans as their decompositions). Their union is a closed solid: each piece is replaced
    by its convex hull, grown by ``REPAIR_INFLATION`` so touching pieces overlap (0.2 mm on
    a 10 cm object), and the pieces are united with manifold3d (exact, manifold output).
    Slivers without volume are dropped; a few open pieces (<= 10%) are closed by their hull.
    Only soups of (nearly) convex pieces are repaired: the hull of a concave piece fills it.

    Raises:
        ValueError: the mesh is open and is not made of closed convex pieces (no safe repair).
    """
    if mesh.is_watertight:
        return mesh, None
    pieces = mesh.split(only_watertight=False)
    closed = [p for p in pieces if p.is_watertight]
    if not pieces or len(closed) < 0.9 * len(pieces):
        raise ValueError("mesh: not watertight and not a union of closed pieces; repair it first")
    filled = sum(p.convex_hull.volume - p.volume for p in closed)
    if filled > HULL_FILL_TOLERANCE * sum(p.volume for p in closed):
        # hulls would fill the hollows of concave pieces: that is no repair
        raise ValueError(f"mesh: not watertight, and its pieces are not convex (hulls add {filled:.3g}); "
                         "repair it first")  # fmt: skip
    grow = REPAIR_INFLATION * float(np.max(mesh.extents))
    solids, skipped = [], 0
    for piece in pieces:
        hull = piece.convex_hull
        if hull.volume <= grow**3:  # a sliver with no volume: nothing to unite
            skipped += 1
            continue
        centre = hull.centroid
        offset = hull.vertices - centre
        radius = float(np.linalg.norm(offset, axis=1).max())
        vertices = (offset * (1.0 + grow / radius) + centre).astype(np.float32)
        solids.append(mf.Manifold(mf.Mesh(vertices, np.asarray(hull.faces, dtype=np.uint32))))
    union = mf.Manifold.batch_boolean(solids, mf.OpType.Add).to_mesh()
    # manifold's output is already indexed; trimesh's vertex merging could only break it
    repaired = trimesh.Trimesh(np.asarray(union.vert_properties)[:, :3], np.asarray(union.tri_verts), process=False)
    if not repaired.is_watertight:
        raise ValueError("mesh: the union of its pieces is not watertight")
    record = {
        "method": "union of the convex hulls of closed pieces (manifold3d)",
        "pieces": len(pieces),
        "open_pieces": len(pieces) - len(closed),
        "skipped_slivers": skipped,
        "inflation_of_longest_side": REPAIR_INFLATION,
        "volume_ratio": round(float(repaired.volume / sum(p.volume for p in closed)), 6),
    }
    return repaired, record


def import_object(src: Path, entry: dict, dest: Path, use_hulls: bool, coacd: CoacdParams,
                  drops: DropSettings) -> BuildReport:  # fmt: skip
    """Import one manifest entry into ``dest / name``."""
    name = entry["name"]
    mesh, repair = make_watertight(trimesh.load(_find_mesh(src, name), force="mesh"))
    parts = None
    source = {k: v for k, v in entry.items() if k not in ("name", "category", "split", "collision")}
    if repair is not None:
        source["visual_repair"] = repair
    hull_dir = src / "collision" / name
    if use_hulls and hull_dir.is_dir():
        hull_files = sorted(p for p in hull_dir.iterdir() if p.suffix.lower() in MESH_SUFFIXES)
        if hull_files:
            parts = [convex_part(trimesh.load(p, force="mesh").vertices) for p in hull_files]
            source["collision_record"] = {k: v for k, v in entry.get("collision", {}).items() if k != "dir"}
    return build_object(mesh, dest / name, name=name, category=entry["category"], split=entry["split"],
                        source=source, parts=parts, coacd=coacd, drops=drops)  # fmt: skip


def import_set(
    src: Path,
    dest: Path,
    *,
    names: list[str] | None = None,
    use_hulls: bool = True,
    coacd: CoacdParams = CoacdParams(),
    drops: DropSettings = DropSettings(),
    jobs: int = 1,
    progress: bool = True,
) -> list[BuildReport]:
    """Import ``src`` (see the module docstring) as an object set at ``dest``.

    Args:
        names: import only these objects (the index lists only them).
        use_hulls: re-use ``collision/<name>/`` hulls where present; False runs CoACD.
        jobs: worker processes.

    Raises:
        ValueError: ``names`` contains objects not in the manifest (the message lists them).
    """
    src, dest = Path(src), Path(dest)
    entries = read_manifest(src)
    if names is not None:
        known = {e["name"] for e in entries}
        unknown = [n for n in names if n not in known]
        if unknown:
            raise ValueError(f"objects: {unknown} not in {src / 'manifest.json'}; valid: {sorted(known)}")
        entries = [e for e in entries if e["name"] in names]
    dest.mkdir(parents=True, exist_ok=True)
    reports = run_jobs(import_object, [(src, e, dest, use_hulls, coacd, drops) for e in entries],
                       jobs=jobs, progress=progress, desc=f"importing {dest.name}")  # fmt: skip
    attribution = src / "ATTRIBUTION.md"
    if attribution.is_file():
        shutil.copyfile(attribution, dest / "ATTRIBUTION.md")
    write_json(
        dest / "index.json",
        {
            "format_version": FORMAT_VERSION,
            "name": dest.name,
            "provenance": {
                "imported_from": src.name,
                "attribution": "ATTRIBUTION.md" if attribution.is_file() else None,
                "hulls": "precomputed where given" if use_hulls else "CoACD (this import)",
            },
            "objects": [{"name": e["name"], "category": e["category"], "split": e["split"]} for e in entries],
        },
    )
    return reports
