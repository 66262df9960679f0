"""An object as a PyMJCF fragment: collision parts, visual mesh and exact inertia.

MuJoCo collides every mesh geom as its convex hull, so each CoACD part is its own mesh
asset and geom. The visual mesh never collides (it is what cameras ray-cast against).
Inertia is given explicitly from the watertight visual mesh: summing the parts' inertia
would count the volume where hulls overlap twice.
"""

from __future__ import annotations

import numpy as np
from dm_control import mjcf

from nonprehensile_gym.constants import CONDIM, FRICTION, OBJECT_DENSITY
from nonprehensile_gym.contact import SOLIMP, SOLREF
from nonprehensile_gym.objects.library import ObjectAsset

OBJECT_BODY = "object"
"""Name of the object's body in its fragment."""

VISUAL_GEOM = "visual"
"""Name of the visual mesh geom (and of its mesh asset): what the cameras see."""

VISUAL_GROUP = 1
"""Geom group of the visual mesh (rendered and ray-cast)."""

COLLISION_GROUP = 3
"""Geom group of the collision parts (hidden in renders by default)."""


def object_fragment(
    asset: ObjectAsset,
    *,
    scale: float = 1.0,
    density: float = OBJECT_DENSITY,
    friction: tuple[float, float, float] = FRICTION,
    visual: bool = True,
    contype: int = 1,
    conaffinity: int = 1,
    model_name: str | None = None,
) -> mjcf.RootElement:
    """Build the object's MJCF model, to be attached to a scene with a free joint.

    Args:
        asset: the object.
        scale: uniform scale factor (1.0 = longest side 10 cm).
        density: kg/m^3.
        friction: (sliding, torsional, rolling) of every collision part.
        visual: include the visual mesh (contype = conaffinity = 0).
        contype, conaffinity: collision bitmasks of the parts.
        model_name: the fragment's model name (its namescope when attached).

    Returns:
        A root element whose worldbody holds one body, ``object``, with an explicit
        inertial, geoms ``part_000``... and, if ``visual``, ``visual``.
    """
    if not np.isfinite(scale) or scale <= 0:
        raise ValueError(f"scale: must be a positive finite number, got {scale!r}")
    if not np.isfinite(density) or density <= 0:
        raise ValueError(f"density: must be a positive finite number, got {density!r}")
    root = mjcf.RootElement(model=model_name or asset.name)
    body = root.worldbody.add("body", name=OBJECT_BODY)
    props = asset.mass_properties
    inertia = np.asarray(props.inertia_per_density) * density * scale**5
    body.add(
        "inertial",
        pos=np.asarray(props.center_of_mass) * scale,
        mass=density * props.volume * scale**3,
        fullinertia=[inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]],
    )
    for i, path in enumerate(asset.collision_paths):
        mesh = root.asset.add("mesh", name=f"part_{i:03d}", file=str(path), scale=[scale] * 3)
        body.add(
            "geom", name=f"part_{i:03d}", type="mesh", mesh=mesh, group=COLLISION_GROUP,
            friction=friction, condim=CONDIM, solref=SOLREF, solimp=SOLIMP, contype=contype,
            conaffinity=conaffinity, rgba=(0.8, 0.4, 0.2, 1.0),
        )  # fmt: skip
    if visual:
        mesh = root.asset.add("mesh", name=VISUAL_GEOM, file=str(asset.visual_path), scale=[scale] * 3)
        body.add(
            "geom", name=VISUAL_GEOM, type="mesh", mesh=mesh, group=VISUAL_GROUP,
            contype=0, conaffinity=0, rgba=(0.85, 0.65, 0.45, 1.0),
        )  # fmt: skip
    return root
