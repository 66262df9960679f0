"""From a raw mesh to a stored object: normalise, decompose, weigh, drop, sample, write.

Both object sets go through :func:`build_object`: the procedural generator hands it a
generated mesh, the importer a scanned one (with precomputed hulls, or without). The files
written depend only on the inputs and the package's code, never on time or paths, so the
same inputs give byte-identical folders.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from nonprehensile_gym.constants import OBJECT_SIZE
from nonprehensile_gym.objects.decompose import (
    CoacdParams,
    convex_part,
    decompose,
    hull_volume_ratio,
    surface_coverage,
)
from nonprehensile_gym.objects.library import FORMAT_VERSION, ObjectAsset
from nonprehensile_gym.objects.stable_poses import DropSettings, find_stable_poses

SURFACE_POINTS = 1024
"""Size of each object's fixed surface sample (the success metric's correspondences)."""

COVERAGE_TOLERANCE = 0.002
"""A surface point within 2 mm of a collision part counts as covered, m."""


@dataclass
class BuildReport:
    """Timings (s) and sizes of one build, for the benchmark; never written to disk."""

    name: str
    parts: int
    coacd_seconds: float | None  # None when hulls were given
    stable_pose_seconds: float
    total_seconds: float
    stats: dict = field(default_factory=dict)


def normalise(mesh: trimesh.Trimesh, parts: list[trimesh.Trimesh] | None = None):
    """Scale uniformly so the longest bounding-box side is ``OBJECT_SIZE`` and move the
    centre of mass (uniform density) to the origin. Applies the same map to ``parts``.

    Returns:
        (mesh, parts, record): the new meshes and {"factor", "offset_m", "source_extents"}.
    """
    factor = OBJECT_SIZE / float(np.max(mesh.extents))
    scaled = mesh.copy()
    scaled.apply_scale(factor)
    offset = -np.asarray(scaled.center_mass)
    scaled.apply_translation(offset)
    moved_parts = None
    if parts is not None:
        moved_parts = [convex_part(np.asarray(p.vertices) * factor + offset) for p in parts]
    record = {
        "factor": float(factor),
        "offset_m": [float(v) for v in offset],
        "source_extents": [float(v) for v in mesh.extents],
    }
    return scaled, moved_parts, record


def build_object(
    mesh: trimesh.Trimesh,
    out_dir: Path,
    *,
    name: str,
    category: str,
    split: str,
    source: dict,
    parts: list[trimesh.Trimesh] | None = None,
    coacd: CoacdParams = CoacdParams(),
    drops: DropSettings = DropSettings(),
    sample_seed: int = 0,
) -> BuildReport:
    """Write one object folder (see :mod:`nonprehensile_gym.objects.library`).

    Args:
        mesh: watertight source mesh, any uniform unit.
        out_dir: the object's folder (replaced if it exists).
        name, category, split: its identity in the set.
        source: provenance and licence, stored verbatim.
        parts: precomputed convex parts in the source mesh's frame; CoACD runs when None.
        coacd, drops: decomposition and stable-pose settings (recorded in the metadata).
        sample_seed: seed of the surface sample.
    """
    start = time.perf_counter()
    if not mesh.is_watertight:
        raise ValueError(f"{name}: the visual mesh must be watertight")
    mesh, parts, scale_record = normalise(mesh, parts)
    coacd_seconds = None
    if parts is None:
        parts, coacd_seconds = decompose(mesh, coacd)
        collision_record = {**coacd.record(), "precomputed": False}
    else:
        collision_record = {**source.get("collision_record", {}), "precomputed": True}

    if out_dir.exists():
        shutil.rmtree(out_dir)
    (out_dir / "collision").mkdir(parents=True)
    mesh.export(out_dir / "visual.stl")
    part_files = []
    for i, part in enumerate(parts):
        part_files.append(f"collision/part_{i:03d}.stl")
        part.export(out_dir / part_files[-1])
    surface = trimesh.sample.sample_surface(mesh, SURFACE_POINTS, seed=sample_seed)[0]
    np.save(out_dir / "surface_points.npy", surface.astype(np.float32))

    # mass properties per unit density; the environment applies density and scale
    unit = mesh.copy()
    unit.density = 1.0
    metadata = {
        "format_version": FORMAT_VERSION,
        "name": name,
        "category": category,
        "split": split,
        "source": {k: v for k, v in source.items() if k != "collision_record"},
        "scale_normalisation": scale_record,
        "visual_mesh": "visual.stl",
        "surface_points": "surface_points.npy",
        "extents_m": _rounded(mesh.extents),
        "mass_properties": {
            "volume": float(unit.volume),
            "center_of_mass": _rounded(unit.center_mass, 12),
            "inertia_per_density": [_rounded(row, 15) for row in unit.moment_inertia],
        },
        "collision": {
            **collision_record,
            "parts": part_files,
            "part_count": len(parts),
            "hull_volume_ratio": round(hull_volume_ratio(mesh, parts), 6),
            "surface_coverage": round(surface_coverage(parts, surface, COVERAGE_TOLERANCE), 6),
            "coverage_tolerance_m": COVERAGE_TOLERANCE,
        },
    }
    asset = ObjectAsset(out_dir, metadata)
    pose_start = time.perf_counter()
    poses, stats = find_stable_poses(asset, drops)
    pose_seconds = time.perf_counter() - pose_start
    metadata["stable_poses"] = [asdict(p) for p in poses]
    metadata["stable_pose_search"] = {**asdict(drops), **stats}
    write_json(out_dir / "object.json", metadata)
    return BuildReport(name, len(parts), coacd_seconds, pose_seconds, time.perf_counter() - start, stats)


def write_json(path: Path, data: dict) -> None:
    """Deterministic JSON: fixed key order, one trailing newline."""
    path.write_text(json.dumps(data, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")


def _rounded(values, digits: int = 9) -> list[float]:
    return [round(float(v), digits) for v in np.asarray(values).ravel()]
