"""Object library benchmark: what building and loading each object set costs.

Prints, per set: build time per object (procedural44: generate + CoACD + stable poses;
housekeep44: import with its precomputed hulls + stable poses), CoACD time per object
(procedural44 as built; housekeep44 by running CoACD on the normalised scan), number of
collision parts, MuJoCo compile time of a one-object scene (floor + object with its visual
mesh), and the size on disk. The housekeep44 rows import from its scanned source folder
(meshes/, collision/, manifest.json: the one ``python -m nonprehensile_gym.objects build-housekeep44
--source DIR`` writes), given with ``--housekeep-source DIR`` or $NONPREHENSILE_GYM_HOUSEKEEP_SOURCE.

    python benchmarks/objects.py                    # 8 objects per set, spread over the index
    python benchmarks/objects.py --objects 44       # every object (several minutes)
    python benchmarks/objects.py --sets procedural44 --no-coacd

Builds go to a temporary folder; the committed and imported sets are only read.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh
from dm_control import mjcf

from nonprehensile_gym.objects import available_sets, load_object_set
from nonprehensile_gym.objects.decompose import CoacdParams, decompose
from nonprehensile_gym.objects.generate import build_procedural
from nonprehensile_gym.objects.importer import import_object, read_manifest
from nonprehensile_gym.objects.mjcf import object_fragment
from nonprehensile_gym.objects.procedural import benchmark_specs
from nonprehensile_gym.objects.stable_poses import floor_scene

HOUSEKEEP_SOURCE = (
    Path(os.environ["NONPREHENSILE_GYM_HOUSEKEEP_SOURCE"]) if os.environ.get("NONPREHENSILE_GYM_HOUSEKEEP_SOURCE") else None
)
"""The default of --housekeep-source: $NONPREHENSILE_GYM_HOUSEKEEP_SOURCE, None where it is unset."""


def compile_seconds(asset, repeats: int = 3) -> float:
    """Median wall time to build the MJCF of a floor + one object and compile it, s."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        root = floor_scene(asset, 1)
        root.attach(object_fragment(asset, model_name="shown")).add("freejoint")
        mjcf.Physics.from_mjcf_model(root)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def folder_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def sample(names: list[str], count: int) -> list[str]:
    index = np.unique(np.linspace(0, len(names) - 1, min(count, len(names))).round().astype(int))
    return [names[i] for i in index]


def bench_set(set_name: str, count: int, coacd: bool, scratch: Path, source: Path | None = None) -> dict:
    """The rows of ``count`` objects of a set; source: housekeep44's scanned source folder."""
    objects = load_object_set(set_name)
    names = sample(objects.names(), count)
    rows = []
    if set_name == "procedural44":
        specs = {s.name: s for s in benchmark_specs()}
    else:
        manifest = {e["name"]: e for e in read_manifest(source)}
    for name in names:
        asset = objects[name]
        if set_name == "procedural44":
            report = build_procedural(specs[name], scratch / set_name, objects.provenance["seed"])
            coacd_s = report.coacd_seconds
        else:
            report = import_object(source, manifest[name], scratch / set_name, True, CoacdParams(),
                                   _drops(asset))  # fmt: skip
            coacd_s = None
            if coacd:
                _, coacd_s = decompose(trimesh.load(asset.visual_path, force="mesh"), CoacdParams())
        rows.append({
            "name": name,
            "build_s": report.total_seconds,
            "stable_pose_s": report.stable_pose_seconds,
            "coacd_s": coacd_s,
            "parts": len(asset.collision_paths),
            "compile_s": compile_seconds(asset),
            "bytes": folder_bytes(asset.root),
        })  # fmt: skip
    return {"set": set_name, "rows": rows, "set_bytes": folder_bytes(objects.root), "objects": len(objects)}


def _drops(asset):
    from nonprehensile_gym.objects.stable_poses import DropSettings

    search = asset.metadata["stable_pose_search"]
    return DropSettings(**{k: search[k] for k in DropSettings.__dataclass_fields__})


def _stats(values: list[float]) -> str:
    values = [v for v in values if v is not None]
    if not values:
        return "-"
    return f"{statistics.mean(values):8.2f} {statistics.median(values):8.2f} {max(values):8.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sets", nargs="+", default=["procedural44", "housekeep44"])
    parser.add_argument("--objects", type=int, default=8, help="objects per set (spread over the index)")
    parser.add_argument("--no-coacd", action="store_true", help="skip CoACD on the imported scans")
    parser.add_argument(
        "--housekeep-source", type=Path, default=HOUSEKEEP_SOURCE, help="housekeep44's scanned source folder"
    )
    args = parser.parse_args()
    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}")
    with tempfile.TemporaryDirectory() as tmp:
        for set_name in args.sets:
            if set_name not in available_sets():
                print(f"\n{set_name}: not available (import it first), skipped")
                continue
            source = args.housekeep_source
            if set_name == "housekeep44" and (source is None or not (source / "manifest.json").is_file()):
                print(f"\n{set_name}: no scanned source folder (--housekeep-source DIR, now {source}), skipped")
                continue
            result = bench_set(set_name, args.objects, not args.no_coacd, Path(tmp), source)
            rows = result["rows"]
            print(f"\n{set_name}: {len(rows)} of {result['objects']} objects; "
                  f"whole set on disk {result['set_bytes'] / 2**20:.1f} MiB")  # fmt: skip
            print(f"{'':28s} {'mean':>8s} {'median':>8s} {'max':>8s}")
            print(f"{'build time / object, s':28s} {_stats([r['build_s'] for r in rows])}")
            print(f"{'  of it stable poses, s':28s} {_stats([r['stable_pose_s'] for r in rows])}")
            print(f"{'CoACD time / object, s':28s} {_stats([r['coacd_s'] for r in rows])}")
            print(f"{'collision parts':28s} {_stats([r['parts'] for r in rows])}")
            print(f"{'compile one-object scene, ms':28s} {_stats([1000 * r['compile_s'] for r in rows])}")
            print(f"{'size on disk / object, KiB':28s} {_stats([r['bytes'] / 1024 for r in rows])}")


if __name__ == "__main__":
    main()
