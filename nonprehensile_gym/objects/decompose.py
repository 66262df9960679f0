"""Convex decomposition with CoACD, and the measures by which a decomposition is judged."""

from __future__ import annotations

import importlib.metadata
import time
from dataclasses import asdict, dataclass

import numpy as np
import trimesh


@dataclass(frozen=True)
class CoacdParams:
    """CoACD parameters: those of the precomputed housekeep44 hulls but for ``max_ch_vertex``."""

    threshold: float = 0.05  # concavity threshold: lower = more, tighter parts
    max_convex_hull: int = 32
    preprocess_mode: str = "auto"
    resolution: int = 2000
    mcts_iterations: int = 100
    mcts_max_depth: int = 3
    decimate: bool = True
    max_ch_vertex: int = 128  # hull vertices: 64 shaved up to 12% off round objects; 128 keeps >= 0.96 of the volume
    seed: int = 0

    def record(self) -> dict:
        return {"tool": f"coacd {coacd_version()}", "params": asdict(self)}


def coacd_version() -> str:
    return importlib.metadata.version("coacd")


def decompose(mesh: trimesh.Trimesh, params: CoacdParams = CoacdParams()) -> tuple[list[trimesh.Trimesh], float]:
    """Run CoACD on a watertight mesh.

    Returns:
        (parts, seconds): convex parts in the mesh's frame and units, and CoACD's run time.
    """
    import coacd

    coacd.set_log_level("error")
    start = time.perf_counter()
    result = coacd.run_coacd(
        coacd.Mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)), **asdict(params)
    )
    seconds = time.perf_counter() - start
    return [convex_part(v, f) for v, f in result], seconds


def convex_part(vertices: np.ndarray, faces: np.ndarray | None = None) -> trimesh.Trimesh:
    """A part as the convex hull of its vertices (what MuJoCo collides anyway), so that
    every stored part is exactly convex and consistently wound."""
    return trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), faces).convex_hull


def hull_volume_ratio(mesh: trimesh.Trimesh, parts: list[trimesh.Trimesh]) -> float:
    """Sum of the parts' volumes over the mesh's volume (>= ~1 when the parts cover it;
    overlapping parts count twice, so it may exceed 1 a little)."""
    return float(sum(p.volume for p in parts) / mesh.volume)


def surface_coverage(parts: list[trimesh.Trimesh], points: np.ndarray, tolerance: float) -> float:
    """Fraction of surface sample ``points`` (n, 3), m, that lie inside some convex part or
    at most ``tolerance`` (m) outside its face planes: how much of the visual surface the
    collision geometry covers."""
    covered = np.zeros(len(points), dtype=bool)
    for part in parts:
        # for a convex polytope, max over faces of the signed plane distance is <= 0 inside
        offsets = np.einsum("fj,fj->f", part.face_normals, part.triangles[:, 0])
        outside = (points @ part.face_normals.T - offsets).max(axis=1)
        covered |= outside <= tolerance
    return float(covered.mean())
