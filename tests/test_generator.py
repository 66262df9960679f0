"""The generator's promises: deterministic output, committed files that it reproduces,
unseen instances that really are new draws, and a wheel that carries the committed set."""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from nonprehensile_gym.objects.procedural import (
    BENCHMARK_COUNTS,
    FAMILIES,
    benchmark_specs,
    generate_mesh,
    pool_specs,
)

REPO = Path(__file__).resolve().parents[1]
FAST_OBJECTS = ("tape_00", "pencil_case_00")  # CoACD takes seconds on these


def _digests(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def _generate_in_subprocess(out: Path, seed: int = 0) -> None:
    code = (
        "import sys; from pathlib import Path\n"
        "from nonprehensile_gym.objects.generate import generate_set\n"
        "from nonprehensile_gym.objects.procedural import benchmark_specs\n"
        f"specs = [s for s in benchmark_specs() if s.name in {FAST_OBJECTS!r}]\n"
        f"generate_set(Path({str(out)!r}), seed={seed}, specs=specs, progress=False)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=out.parent)


@pytest.fixture(scope="module")
def two_generations(tmp_path_factory):
    """The same objects generated (CoACD and stable poses included) in two processes."""
    root = tmp_path_factory.mktemp("generations")
    a, b = root / "a" / "procedural44", root / "b" / "procedural44"
    a.parent.mkdir()
    b.parent.mkdir()
    _generate_in_subprocess(a)
    _generate_in_subprocess(b)
    return a, b


@pytest.mark.slow
def test_the_same_seed_gives_identical_files_across_processes(two_generations):
    a, b = two_generations
    digests_a, digests_b = _digests(a), _digests(b)
    assert len(digests_a) > 10
    assert digests_a == digests_b


@pytest.mark.slow
def test_the_generator_reproduces_the_committed_set(two_generations, procedural44):
    """Regenerated objects equal the committed ones byte for byte, as long as the geometry
    and physics libraries are the versions that made the committed set."""
    recorded = procedural44.provenance
    for lib in ("manifold3d", "trimesh", "coacd", "mujoco"):
        if importlib.metadata.version(lib) != recorded[lib]:
            pytest.skip(f"{lib} {importlib.metadata.version(lib)} differs from the committed set's {recorded[lib]}")
    a, _ = two_generations
    for name in FAST_OBJECTS:
        assert _digests(a / name) == _digests(procedural44.root / name), name


def test_a_different_seed_or_instance_gives_a_different_object():
    base = generate_mesh("mug", 0, seed=0)
    assert np.array_equal(base.vertices, generate_mesh("mug", 0, seed=0).vertices)
    for other in (generate_mesh("mug", 0, seed=1), generate_mesh("mug", 1, seed=0)):
        assert other.vertices.shape != base.vertices.shape or not np.allclose(other.vertices, base.vertices)


def test_benchmark_specs_follow_the_hacman_structure():
    specs = benchmark_specs()
    assert len(specs) == 44 and len({s.name for s in specs}) == 44
    assert [sum(c.values()) for c in BENCHMARK_COUNTS.values()] == [32, 7, 5]
    assert set(FAMILIES) - {"cube"} == {c for counts in BENCHMARK_COUNTS.values() for c in counts}
    # unseen instances are new draws of train families, never a train instance again
    train = {(s.category, s.index) for s in specs if s.split == "train"}
    unseen = [(s.category, s.index) for s in specs if s.split == "unseen_instance"]
    assert not train & set(unseen) and {c for c, _ in unseen} <= {c for c, _ in train}


def test_every_family_makes_watertight_pool_instances():
    """The procedural training pool: extra draws of every train category, all closed solids."""
    specs = pool_specs(2)
    assert len(specs) == 2 * 18
    assert not {s.name for s in specs} & {s.name for s in benchmark_specs()}
    for spec in specs[::2]:
        mesh = generate_mesh(spec.category, spec.index, seed=0)
        assert mesh.is_watertight and mesh.volume > 0, spec.name
    with pytest.raises(ValueError, match="valid"):
        pool_specs(1, ["spaceship"])
    with pytest.raises(ValueError, match="category"):
        generate_mesh("spaceship", 0, seed=0)


@pytest.mark.slow
def test_a_built_wheel_carries_procedural44(tmp_path):
    """From a wheel (not the checkout), load_object_set finds the set as package data."""
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(REPO), "--no-deps", "--no-build-isolation",
         "-w", str(tmp_path), "-q"],
        check=True,
    )  # fmt: skip
    (wheel,) = tmp_path.glob("nonprehensile_gym-*.whl")
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as zf:
        names = zf.namelist()
        assert "nonprehensile_gym/_data/meshes/procedural44/index.json" in names
        assert any(n.endswith(".dist-info/licenses/LICENSE") or n.endswith(".dist-info/LICENSE") for n in names)
        zf.extractall(site)
    code = (
        "import json, nonprehensile_gym\n"
        "from nonprehensile_gym.objects import load_object_set\n"
        "s = load_object_set('procedural44')\n"
        "print(json.dumps([nonprehensile_gym.__file__, str(s.root), len(s), len(s['mug_00'].stable_poses)]))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(site), "NONPREHENSILE_GYM_OBJECT_SETS": ""}
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True,
                         cwd=tmp_path, env=env)  # fmt: skip
    module_file, root, count, poses = json.loads(out.stdout.strip().splitlines()[-1])
    assert module_file.startswith(str(site)) and root.startswith(str(site))
    assert count == 44 and poses >= 1
