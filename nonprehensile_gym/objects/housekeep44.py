"""Building the scanned ``housekeep44`` set from the public HACMan mesh release.

    python -m nonprehensile_gym.objects build-housekeep44 --hacman HACMAN --hacmanpp HACMANPP [DEST]

HACMAN and HACMANPP are each a git clone (work tree or bare), a plain folder of the repository's
files, or a URL to clone: https://github.com/HACMan-2023/HACMan (MIT) at ``HACMAN_COMMIT``, and
https://github.com/JiangBowen0008/HACManPP at ``HACMANPP_COMMIT``, which holds the ten meshes whose
full HACMan file is large (HACMan's full mesh is decimated instead where ``--hacmanpp`` is not given).
The command writes a *source folder* in the importer's layout (``importer.py``)::

    SOURCE/manifest.json            one entry per object: category, split, provenance, processing
    SOURCE/ATTRIBUTION.md           the upstream datasets, their licence and the HACMan provenance
    SOURCE/meshes/<name>.stl        the scan, <= MAX_FACES triangles, the source's units (m)
    SOURCE/collision/<name>/part_*.stl   its CoACD hulls (``HULL_PARAMS``)

and then imports that folder as the object set DEST. The meshes are adaptations of Google Scanned
Objects, YCB and ReplicaCAD (all CC BY 4.0): the source folder and the set are data under that licence
and are never committed; this module holds names and metadata only (``OBJECTS``).
"""

from __future__ import annotations

import io
import json
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from nonprehensile_gym.objects.decompose import CoacdParams, coacd_version, decompose
from nonprehensile_gym.objects.parallel import run_jobs

HACMAN_REPO = "HACMan-2023/HACMan"
HACMAN_COMMIT = "e040169a70549d3a9822ec1426231a37644e823e"
HACMAN_MESHES = "bin_env/assets/housekeep_all/models_processed/meshes"
HACMANPP_REPO = "JiangBowen0008/HACManPP"
HACMANPP_COMMIT = "2d21ae6e7e223ab1decc9814a7b071aeed4aebe2"
HACMANPP_MESHES = "hacman_bin/assets/housekeep_all/models_processed/meshes_decomposed"

MAX_FACES = 4000
"""Triangles of a built visual mesh at most: enough for the ray-cast cameras' 5 mm voxels, and a
fraction of the full scans' 20k-65k, which cost compile time and memory in every scene."""

HULL_PARAMS = CoacdParams(max_ch_vertex=64)
"""CoACD parameters of the built hulls (the importer's default keeps 128 hull vertices; these
hulls were computed with 64, and a rebuild must give the same kind of set)."""

LICENSE = "CC-BY-4.0"
DATASETS = {"GSO": "GoogleScannedObjects", "YCB": "YCB", "ReplicaCAD": "ReplicaCAD"}


@dataclass(frozen=True)
class ScannedObject:
    """One object of the benchmark: its HACMan name, class, split, and where its scan comes from."""

    name: str  # HACMan's file stem: <category>_<original id>_M ("_M": HACMan's medium size)
    category: str
    split: str  # train | unseen_instance | unseen_category
    dataset: str  # GoogleScannedObjects | YCB | ReplicaCAD
    source: str  # hacman | hacmanpp: the repository whose mesh file is used
    replaces_hacman_object: str | None = None  # HACMan's object of unverified licence it stands for

    @property
    def original_id(self) -> str:
        """The object's id in its dataset (the name without HACMan's prefix and size suffix)."""
        stem = self.name.removesuffix("_M")
        prefix = f"{self.category}_"
        return stem[len(prefix):] if stem.startswith(prefix) else stem.split("_", 1)[1]

    @property
    def origin_path(self) -> str:
        """The mesh file's path inside its repository."""
        if self.source == "hacmanpp":
            return f"{HACMANPP_MESHES}/{self.name}/{self.name}.stl"
        return f"{HACMAN_MESHES}/{self.name}.stl"


# HACMan's "thick" split (bin_env/assets/housekeep_all/dataset_split.json) restricted to its 44 objects,
# with three kitchen_set objects of unverified licence replaced by CC BY scans of the same category
# (REPLACES). Columns: name, category, split, dataset, source.
_TABLE = """
bottle_021_bleach_cleanser_M                                                   bottle           train            YCB         hacman
bottle_frl_apartment_kitchen_utensil_09_M                                      bottle           train            ReplicaCAD  hacman
bowl_frl_apartment_bowl_01_M                                                   bowl             train            ReplicaCAD  hacman
camera_frl_apartment_camera_02_M                                               camera           train            ReplicaCAD  hacman
can_002_heavy_master_chef_can_M                                                can              train            YCB         hacman
can_005_tomato_soup_can_M                                                      can              train            YCB         hacman
canister_Nescafe_Tasters_Choice_Instant_Coffee_Decaf_House_Blend_Light_7_oz_M  canister         train            GSO         hacman
cup_065-a_cups_M                                                               cup              train            YCB         hacmanpp
cup_065-f_cups_M                                                               cup              train            YCB         hacmanpp
cup_BIA_Cordon_Bleu_White_Porcelain_Utensil_Holder_900028_M                    cup              train            GSO         hacman
cup_Ecoforms_Cup_B4_SAN_M                                                      cup              train            GSO         hacmanpp
cup_frl_apartment_kitchen_utensil_06_M                                         cup              train            ReplicaCAD  hacmanpp
flashlight_HeavyDuty_Flashlight_M                                              flashlight       train            GSO         hacman
hand_bell_Cole_Hardware_School_Bell_Solid_Brass_38_M                           hand_bell        train            GSO         hacmanpp
headphone_Razer_Kraken_Pro_headset_Full_size_Black_M                           headphone        train            GSO         hacmanpp
lego_block_073-b_lego_duplo_M                                                  lego_block       train            YCB         hacmanpp
mug_025_mug_M                                                                  mug              train            YCB         hacman
mug_Room_Essentials_Mug_White_Yellow_M                                         mug              train            GSO         hacman
mug_Threshold_Porcelain_Coffee_Mug_All_Over_Bead_White_M                       mug              train            GSO         hacman
cup_frl_apartment_cup_05_M                                                     mug              train            ReplicaCAD  hacman
pencil_case_Olive_Kids_Robots_Pencil_Case_M                                    pencil_case      train            GSO         hacman
pencil_case_Wishbone_Pencil_Case_M                                             pencil_case      train            GSO         hacman
pill_bottle_Beta_Glucan_M                                                      pill_bottle      train            GSO         hacman
pill_bottle_Germanium_GE132_M                                                  pill_bottle      train            GSO         hacman
pitcher_Threshold_Porcelain_Pitcher_White_M                                    pitcher          train            GSO         hacman
plant_container_Central_Garden_Flower_Pot_Goo_425_M                            plant_container  train            GSO         hacmanpp
plant_container_Ecoforms_Plant_Container_Quadra_Turquoise_QP12_M               plant_container  train            GSO         hacmanpp
rubiks_cube_077_rubiks_cube_M                                                  rubiks_cube      train            YCB         hacman
salt_shaker_Wilton_Pearlized_Sugar_Sprinkles_525_oz_Gold_M                     salt_shaker      train            GSO         hacman
salt_shaker_frl_apartment_kitchen_utensil_03_M                                 salt_shaker      train            ReplicaCAD  hacman
teapot_Threshold_Porcelain_Teapot_White_M                                      teapot           train            GSO         hacman
pitcher_019_pitcher_base_M                                                     pitcher          train            YCB         hacman
plant_container_Sapota_Threshold_4_Ceramic_Round_Planter_Red_M                 plant_container  unseen_instance  GSO         hacmanpp
pill_bottle_Pet_Dophilus_powder_M                                              pill_bottle      unseen_instance  GSO         hacman
canister_Organic_Whey_Protein_Vanilla_M                                        canister         unseen_instance  GSO         hacman
can_Don_Franciscos_Gourmet_Coffee_Medium_Decaf_100_Colombian_12_oz_340_g_M     can              unseen_instance  GSO         hacman
bottle_Weston_No_33_Signature_Sausage_Tonic_12_fl_oz_M                         bottle           unseen_instance  GSO         hacman
pencil_case_Pinwheel_Pencil_Case_M                                             pencil_case      unseen_instance  GSO         hacman
salt_shaker_frl_apartment_kitchen_utensil_02_M                                 salt_shaker      unseen_instance  ReplicaCAD  hacman
lunch_bag_US_Army_Stash_Lunch_Bag_M                                            lunch_bag        unseen_category  GSO         hacman
lunch_bag_Olive_Kids_Birdie_Munch_n_Lunch_M                                    lunch_bag        unseen_category  GSO         hacman
marker_040_large_marker_M                                                      marker           unseen_category  YCB         hacman
tape_Cole_Hardware_Antislip_Surfacing_Material_White_M                         tape             unseen_category  GSO         hacman
lens_Nikon_1_AW1_w11275mm_Lens_Silver_M                                        lens             unseen_category  GSO         hacman
"""

REPLACES = {
    "bowl_frl_apartment_bowl_01_M": "bowl_kitchen_set_kitchen_set_bowl_M",
    "cup_frl_apartment_cup_05_M": "mug_kitchen_set_kitchen_set_mug_2_M",
    "pitcher_019_pitcher_base_M": "teapot_kitchen_set_kitchen_set_kettle_M",
}

OBJECTS: tuple[ScannedObject, ...] = tuple(
    ScannedObject(name, category, split, DATASETS[dataset], source, REPLACES.get(name))
    for name, category, split, dataset, source in (line.split() for line in _TABLE.strip().splitlines())
)
"""The 44 objects in the set's order: 32 train (18 categories), 7 unseen instances, 5 unseen categories."""

ATTRIBUTION = f"""# housekeep44: sources and licences

The 44 meshes of this folder are adaptations of 3D scans released under the Creative Commons
Attribution 4.0 International licence (CC BY 4.0, https://creativecommons.org/licenses/by/4.0/).
Each object's dataset, id in that dataset and source file are in manifest.json
(`dataset`, `original_id`, `origin`).

Datasets
- Google Scanned Objects: Downs et al., "Google Scanned Objects: A High-Quality Dataset of 3D
  Scanned Household Items", ICRA 2022. CC BY 4.0.
- YCB Object and Model Set: Calli et al., "The YCB object and model set", 2015/2017. CC BY 4.0.
- ReplicaCAD: Szot et al., "Habitat 2.0: Training Home Assistants to Rearrange their Habitat",
  NeurIPS 2021. CC BY 4.0.

Selection, rescaling to HACMan's medium size and watertight processing: the HACMan authors
(Zhou et al., CoRL 2023), {HACMAN_REPO} (MIT), commit {HACMAN_COMMIT},
{HACMAN_MESHES}/*.stl; ten meshes from {HACMANPP_REPO} (HACMan++), commit
{HACMANPP_COMMIT}, {HACMANPP_MESHES}/<name>/<name>.stl.
Object list and split: HACMan's, with three objects of unverified licence replaced by CC BY
scans of the same category (manifest field `replaces_hacman_object`).

Changes made by nonprehensile-gym's build-housekeep44: quadric decimation to at most {MAX_FACES}
triangles (fast-simplification), duplicate face pairs removed, trivial holes filled; convex
decomposition with CoACD (parameters in manifest.json). No other geometric change.
"""


class SourceTree:
    """The files of one public repository at one commit.

    ``location`` is a git clone (work tree or bare; files are read at ``commit``, which must be in
    it), a plain folder of the repository's files (read as they are), or a URL, cloned into
    ``cache`` on first use."""

    def __init__(self, location: str | Path, repo: str, commit: str, cache: Path):
        self.repo, self.commit = repo, commit
        text = str(location)
        if re.match(r"^(https?|ssh|git)://|^git@", text):
            target = Path(cache) / repo.replace("/", "+")
            if not (target / "HEAD").is_file() and not (target / ".git").exists():
                target.parent.mkdir(parents=True, exist_ok=True)
                subprocess.run(["git", "clone", "--bare", "--quiet", text, str(target)], check=True)
            location = target
        self.root = Path(location).expanduser()
        if not self.root.is_dir():
            raise FileNotFoundError(f"{repo}: {self.root} is not a folder (give a clone, a folder or a URL)")
        self.git = self._has_commit()

    def _has_commit(self) -> bool:
        try:
            done = subprocess.run(["git", "-C", str(self.root), "cat-file", "-e", f"{self.commit}^{{commit}}"],
                                  capture_output=True)  # fmt: skip
        except FileNotFoundError:  # no git on this machine: read the folder as it is
            return False
        if done.returncode == 0:
            return True
        inside = subprocess.run(["git", "-C", str(self.root), "rev-parse", "--git-dir"], capture_output=True)
        if inside.returncode == 0:
            raise ValueError(f"{self.repo}: {self.root} is a git clone without commit {self.commit}; "
                             f"run: git -C {self.root} fetch origin {self.commit}")  # fmt: skip
        return False

    @property
    def verified_commit(self) -> str | None:
        """The commit the files were read at; None for a plain folder (its version is not known)."""
        return self.commit if self.git else None

    def read(self, path: str) -> bytes:
        """The bytes of ``path`` (relative to the repository's root).

        Raises:
            FileNotFoundError: the repository has no such file at that commit.
        """
        if self.git:
            done = subprocess.run(["git", "-C", str(self.root), "show", f"{self.commit}:{path}"], capture_output=True)
            if done.returncode != 0:
                raise FileNotFoundError(f"{self.repo}@{self.commit[:7]}: no file {path}")
            return done.stdout
        file = self.root / path
        if not file.is_file():
            raise FileNotFoundError(f"{self.repo}: no file {file}")
        return file.read_bytes()


def drop_duplicate_face_pairs(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, int]:
    """Remove every face whose three vertices another face also has (a scan's doubled, usually
    opposite-wound, sheets: both copies go, since neither bounds a volume). Returns the mesh and
    the number of faces removed."""
    key = np.sort(np.asarray(mesh.faces), axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    keep = counts[inverse.ravel()] == 1
    if keep.all():
        return mesh, 0
    kept = trimesh.Trimesh(mesh.vertices, np.asarray(mesh.faces)[keep], process=False)
    kept.remove_unreferenced_vertices()
    return kept, int((~keep).sum())


def process_mesh(mesh: trimesh.Trimesh, decimate: bool, max_faces: int = MAX_FACES) -> tuple[trimesh.Trimesh, str]:
    """The visual mesh of the set from a source mesh, and a description of what was done.

    ``decimate``: quadric decimation (fast-simplification) to at most ``max_faces`` triangles, for
    HACMan's full-resolution scans; HACMan++'s meshes are already decimated, and only get the
    clean-up (duplicate face pairs removed, holes of three or four edges filled)."""
    steps = []
    if decimate and len(mesh.faces) > max_faces:
        import fast_simplification

        # a reduction ratio, not a target count: the library lands at or just below the count
        reduction = 1.0 - max_faces / len(mesh.faces)
        vertices, faces = fast_simplification.simplify(np.asarray(mesh.vertices), np.asarray(mesh.faces),
                                                       target_reduction=reduction)  # fmt: skip
        mesh = trimesh.Trimesh(vertices, faces)
        steps.append(f"quadric decimation to <={max_faces} faces (fast-simplification)")
    elif not decimate:
        steps.append("already decimated by the HACMan++ authors")
    mesh, dropped = drop_duplicate_face_pairs(mesh)
    steps.append("duplicate face pairs dropped")
    if not decimate and not mesh.is_watertight:
        mesh.fill_holes()  # trimesh fills only holes it can close with one or two triangles
        steps.append("trivial holes filled")
    return mesh, ", ".join(steps)


def _stl_bytes(mesh: trimesh.Trimesh) -> bytes:
    return mesh.export(file_type="stl")


def build_object(obj: ScannedObject, hacman: SourceTree, hacmanpp: SourceTree | None, out: Path,
                 params: CoacdParams = HULL_PARAMS) -> dict:  # fmt: skip
    """Write one object's mesh and hulls into the source folder ``out``; return its manifest entry."""
    tree, path = (hacmanpp, obj.origin_path) if obj.source == "hacmanpp" and hacmanpp is not None else (None, None)
    if tree is None:  # HACMan's own full mesh (the fallback for the HACMan++ objects)
        tree, path = hacman, f"{HACMAN_MESHES}/{obj.name}.stl"
    try:
        data = tree.read(path)
    except FileNotFoundError as e:
        hint = " (its mesh is in HACMan++: pass --hacmanpp)" if obj.source == "hacmanpp" and hacmanpp is None else ""
        raise FileNotFoundError(f"{obj.name}: {e}{hint}") from None
    full = trimesh.load(io.BytesIO(data), file_type="stl", force="mesh")
    mesh, processing = process_mesh(full, decimate=tree is hacman)
    mesh_file = out / "meshes" / f"{obj.name}.stl"
    mesh_file.parent.mkdir(parents=True, exist_ok=True)
    mesh_file.write_bytes(_stl_bytes(mesh))
    parts, _ = decompose(mesh, params)
    hull_dir = out / "collision" / obj.name
    shutil.rmtree(hull_dir, ignore_errors=True)
    hull_dir.mkdir(parents=True)
    hull_bytes = 0
    for i, part in enumerate(parts):
        data = _stl_bytes(part)
        (hull_dir / f"part_{i:03d}.stl").write_bytes(data)
        hull_bytes += len(data)
    record = params.record()
    return {
        "name": obj.name,
        "category": obj.category,
        "split": obj.split,
        "dataset": obj.dataset,
        "original_id": obj.original_id,
        "license": LICENSE,
        "replaces_hacman_object": obj.replaces_hacman_object,
        "faces": int(len(mesh.faces)),
        "watertight": bool(mesh.is_watertight),
        "extents_m": [round(float(x), 4) for x in mesh.extents],
        "bytes": mesh_file.stat().st_size,
        "origin": {
            "repo": tree.repo,
            "commit": tree.verified_commit,
            "path": path,
            "full_faces": int(len(full.faces)),
            "full_watertight": bool(full.is_watertight),
            "processing": processing,
        },
        "collision": {
            "dir": f"collision/{obj.name}",
            "hulls": len(parts),
            "bytes": hull_bytes,
            "tool": f"coacd {coacd_version()}",
            "params": record["params"],
        },
    }


def select(names: list[str] | None) -> list[ScannedObject]:
    """The objects named (all where ``names`` is None), in the set's order.

    Raises:
        ValueError: a name is not one of ``OBJECTS`` (the message lists the valid ones)."""
    if names is None:
        return list(OBJECTS)
    known = {o.name for o in OBJECTS}
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"objects: {unknown} are not housekeep44 objects; valid: {sorted(known)}")
    return [o for o in OBJECTS if o.name in names]


def build_source(hacman: str | Path, out: Path, *, hacmanpp: str | Path | None = None, names: list[str] | None = None,
                 cache: Path | None = None, jobs: int = 1, progress: bool = True) -> list[dict]:  # fmt: skip
    """Write the source folder ``out`` (module docstring) from the two repositories; returns the manifest.

    Args:
        hacman, hacmanpp: a clone, a folder or a URL of each repository (``SourceTree``).
        names: build only these objects (the manifest lists only them).
        cache: where URLs are cloned (default ``out/.clones``).
        jobs: worker processes (CoACD takes 1-80 s an object).
    """
    out = Path(out)
    cache = Path(cache) if cache is not None else out / ".clones"
    trees = (SourceTree(hacman, HACMAN_REPO, HACMAN_COMMIT, cache),
             SourceTree(hacmanpp, HACMANPP_REPO, HACMANPP_COMMIT, cache) if hacmanpp is not None else None)  # fmt: skip
    objects = select(names)
    out.mkdir(parents=True, exist_ok=True)
    manifest = run_jobs(build_object, [(o, *trees, out) for o in objects], jobs=jobs, progress=progress,
                        desc="building housekeep44 meshes and hulls")  # fmt: skip
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
    (out / "ATTRIBUTION.md").write_text(ATTRIBUTION, encoding="utf-8")
    return manifest
