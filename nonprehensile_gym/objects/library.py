"""Reading object sets: the on-disk format, the search path and the listing API.

An object set is a folder::

    <set>/
      index.json              format version, set name, provenance, [{name, category, split}]
      ATTRIBUTION.md          (imported sets) the sources' licences, copied verbatim
      <object>/
        object.json           metadata, mass properties, CoACD record, stable poses
        visual.stl            watertight visual mesh, object frame, m, scale 1.0
        collision/part_000.stl, part_001.stl, ...   one convex hull per file
        surface_points.npy    (S, 3) float32, fixed seeded surface sample, object frame, m

The object frame has its origin at the centre of mass of the visual mesh (uniform density)
and keeps the source mesh's axes; at scale 1.0 the longest side of the axis-aligned
bounding box is ``OBJECT_SIZE`` (10 cm). The environment scales everything uniformly.

Set names are looked up in, in order: the folders of ``$NONPREHENSILE_GYM_OBJECT_SETS``
(``os.pathsep``-separated), the package's own ``data/meshes`` (the committed
``procedural44``; in an editable install that is the checkout's ``data/meshes``, in a wheel
it is package data), and the user data folder ``$XDG_DATA_HOME/nonprehensile_gym/object_sets``
(default ``~/.local/share/...``), where ``python -m nonprehensile_gym.objects import``
writes by default. Anything else can be loaded by path.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from nonprehensile_gym.constants import SPLITS

FORMAT_VERSION = 1
"""Version of the object-set format written by this package."""

DEFAULT_SET = "procedural44"

_PACKAGE_DIR = Path(__file__).resolve().parents[1]


def search_path() -> list[Path]:
    """Folders searched for object sets by name, highest priority first."""
    env = os.environ.get("NONPREHENSILE_GYM_OBJECT_SETS", "")
    folders = [Path(p).expanduser() for p in env.split(os.pathsep) if p]
    folders.append(_PACKAGE_DIR / "_data" / "meshes")  # inside a built wheel
    folders.append(_PACKAGE_DIR.parent / "data" / "meshes")  # an editable checkout
    folders.append(user_data_dir())
    return folders


def user_data_dir() -> Path:
    """Where imported object sets go by default (outside any git checkout)."""
    base = os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share"
    return Path(base) / "nonprehensile_gym" / "object_sets"


def available_sets() -> dict[str, Path]:
    """Set name -> folder, for every set found on the search path."""
    found: dict[str, Path] = {}
    for folder in search_path():
        if folder.is_dir():
            for index in sorted(folder.glob("*/index.json")):
                found.setdefault(index.parent.name, index.parent)
    return found


@dataclass(frozen=True)
class StablePose:
    """A resting pose of the object on a flat floor, found by drop-and-settle.

    Attributes:
        quat: (4,) orientation of the object frame in the world, (w, x, y, z). The yaw is
            canonical (arbitrary); any rotation about world z is equally stable.
        height: height of the object frame's origin (its centre of mass) above the floor
            at scale 1.0, m. At scale ``s`` it is ``s * height``.
        probability: fraction of random drops that settled into this pose.
    """

    quat: tuple[float, float, float, float]
    height: float
    probability: float


@dataclass(frozen=True)
class MassProperties:
    """Mass properties of the visual mesh per unit density at scale 1.0.

    At density ``rho`` (kg/m^3) and scale ``s``: mass = rho * s^3 * volume and
    inertia = rho * s^5 * inertia_per_density (about the centre of mass).
    """

    volume: float  # m^3
    center_of_mass: tuple[float, float, float]  # m, ~0 by construction of the frame
    inertia_per_density: tuple[tuple[float, float, float], ...]  # (3, 3), m^5


class ObjectAsset:
    """One object of a set: paths to its meshes, its metadata and its stable poses."""

    def __init__(self, root: Path, metadata: dict | None = None):
        self.root = Path(root)
        self.metadata = metadata if metadata is not None else _read_json(self.root / "object.json")
        self.name: str = self.metadata["name"]
        self.category: str = self.metadata["category"]
        self.split: str = self.metadata["split"]

    def __repr__(self) -> str:
        return f"ObjectAsset({self.name!r}, category={self.category!r}, split={self.split!r})"

    @property
    def visual_path(self) -> Path:
        return self.root / self.metadata["visual_mesh"]

    @property
    def collision_paths(self) -> list[Path]:
        return [self.root / p for p in self.metadata["collision"]["parts"]]

    @cached_property
    def stable_poses(self) -> list[StablePose]:
        return [
            StablePose(tuple(p["quat"]), p["height"], p["probability"])
            for p in self.metadata.get("stable_poses", [])
        ]

    @cached_property
    def mass_properties(self) -> MassProperties:
        m = self.metadata["mass_properties"]
        inertia = tuple(tuple(row) for row in m["inertia_per_density"])
        return MassProperties(m["volume"], tuple(m["center_of_mass"]), inertia)

    @cached_property
    def surface_points(self) -> np.ndarray:
        """(S, 3) float32, m: the fixed surface sample in the object frame at scale 1.0."""
        points = np.load(self.root / self.metadata["surface_points"])
        points.setflags(write=False)
        return points


class ObjectSet:
    """An object set on disk (see the module docstring for the format)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        index_path = self.root / "index.json"
        if not index_path.is_file():
            raise FileNotFoundError(f"object set: {self.root} has no index.json")
        self.index = _read_json(index_path)
        version = self.index.get("format_version")
        if version != FORMAT_VERSION:
            raise ValueError(
                f"object set {self.root}: format_version {version!r}; this package reads {FORMAT_VERSION}"
            )
        self.name: str = self.index["name"]
        self.provenance: dict = self.index.get("provenance", {})
        self._entries = {e["name"]: e for e in self.index["objects"]}
        self._assets: dict[str, ObjectAsset] = {}

    def __repr__(self) -> str:
        return f"ObjectSet({self.name!r}, {len(self)} objects, root={str(self.root)!r})"

    def __len__(self) -> int:
        return len(self._entries)

    def __iter__(self) -> Iterator[ObjectAsset]:
        return (self[name] for name in self._entries)

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def names(self, split: str = "all", category: str | None = None) -> list[str]:
        """Object names in index order, filtered by split ("all" for every split) and category.

        Raises:
            ValueError: unknown split or category (the message lists the valid values).
        """
        check_split(split)
        if category is not None and category not in self.categories():
            raise ValueError(f"category: unknown {category!r}; valid: {self.categories()}")
        return [
            name
            for name, e in self._entries.items()
            if split in ("all", e["split"]) and category in (None, e["category"])
        ]

    def categories(self, split: str = "all") -> list[str]:
        """Sorted category names present in ``split``."""
        check_split(split)
        return sorted({e["category"] for e in self._entries.values() if split in ("all", e["split"])})

    def __getitem__(self, name: str) -> ObjectAsset:
        if name not in self._entries:
            raise KeyError(f"object: unknown {name!r} in set {self.name!r}; valid: {list(self._entries)}")
        if name not in self._assets:
            asset = ObjectAsset(self.root / name)
            if (asset.category, asset.split) != (self._entries[name]["category"], self._entries[name]["split"]):
                raise ValueError(f"object set {self.name}: index and {name}/object.json disagree")
            self._assets[name] = asset
        return self._assets[name]


def check_split(split: str) -> None:
    """Raise a ValueError naming the valid splits unless ``split`` is one of them."""
    valid = ("all", *SPLITS)
    if split not in valid:
        raise ValueError(f"split: unknown {split!r}; valid: {list(valid)}")


def load_object_set(name_or_path: str | Path = DEFAULT_SET) -> ObjectSet:
    """Load an object set by name (see :func:`search_path`) or by folder path.

    Raises:
        ValueError: the name is neither a set on the search path nor a folder; the message
            lists the sets found (and how to import ``housekeep44``).
    """
    path = Path(name_or_path).expanduser()
    if (path / "index.json").is_file():
        return ObjectSet(path)
    sets = available_sets()
    if str(name_or_path) in sets:
        return ObjectSet(sets[str(name_or_path)])
    hint = ""
    if str(name_or_path) == "housekeep44":
        hint = (" (build it first: python -m nonprehensile_gym.objects build-housekeep44 --hacman HACMAN_CHECKOUT"
                " --hacmanpp HACMANPP_CHECKOUT; see docs/object_sets.md)")
    raise ValueError(
        f"object_set: {str(name_or_path)!r} is not a set on the search path or a folder with an "
        f"index.json{hint}; available: {sorted(sets)}"
    )


def _read_json(path: Path) -> dict:
    with open(path, encoding="utf-8") as f:
        return json.load(f)
