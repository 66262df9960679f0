"""Physical constants of the benchmark, shared by the object library and the scene.

Values follow the HACMan task (docs/reference.md, with their sources): they are part of the
benchmark's definition, so every module reads them from here instead of repeating them.
"""

from __future__ import annotations

TIMESTEP = 0.002
"""Physics timestep, s."""

FRICTION = (0.5, 0.005, 0.0001)
"""Object-bin friction (sliding, torsional, rolling); MuJoCo combines geoms by max."""

CONDIM = 4
"""Contact dimensionality: normal, 2 tangential and torsional friction."""

OBJECT_DENSITY = 50.0
"""Object density, kg/m^3 (the objects weigh about 0.4-86 g: the cube at scale 1.2 the heaviest)."""

OBJECT_SIZE = 0.1
"""Longest side of an object's axis-aligned bounding box at scale 1.0, m."""

SCALE_FACTORS = (0.8, 0.9, 1.0, 1.1, 1.2)
"""Per-episode uniform scale factors of the environment."""

SPLITS = ("train", "unseen_instance", "unseen_category")
"""The benchmark's object splits."""
