"""Render a contact sheet (PNG) of an object set: every object in its most probable stable
pose, the visual mesh beside its CoACD parts, labelled with name, split and part count.

    python scripts/contact_sheet.py procedural44 docs/procedural44.png
    python scripts/contact_sheet.py housekeep44 runs/housekeep44.png

Needs an OpenGL backend for MuJoCo's renderer: on a Linux machine without a display,
the renderer uses EGL or OSMesa unless ``MUJOCO_GL`` is set (on Debian
``apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import nonprehensile_rl  # noqa: F401  (first: a program's OpenGL backend, which mujoco reads at import)

# isort: split
import mujoco
import numpy as np
from dm_control import mjcf
from PIL import Image, ImageDraw

from nonprehensile_gym.objects import ObjectAsset, load_object_set
from nonprehensile_gym.objects.mjcf import object_fragment
from nonprehensile_gym.rendering import make_renderer

SPLIT_COLOURS = {"train": (70, 120, 200), "unseen_instance": (60, 160, 90), "unseen_category": (200, 110, 50)}
PALETTE = np.array([[0.9, 0.3, 0.3], [0.3, 0.7, 0.3], [0.3, 0.4, 0.9], [0.9, 0.7, 0.2],
                    [0.7, 0.3, 0.8], [0.2, 0.8, 0.8], [0.9, 0.5, 0.6], [0.5, 0.5, 0.2]])  # fmt: skip


def _scene(asset: ObjectAsset) -> mjcf.RootElement:
    """The visual mesh on the left, its collision parts (one colour each) on the right."""
    root = mjcf.RootElement(model="sheet")
    root.visual.headlight.ambient = (0.45, 0.45, 0.45)
    root.visual.headlight.diffuse = (0.5, 0.5, 0.5)
    root.worldbody.add("light", pos=(0.3, -0.3, 0.6), dir=(-0.4, 0.4, -1.0), diffuse=(0.5, 0.5, 0.5))
    root.worldbody.add("geom", type="plane", size=(5, 5, 0.01), rgba=(0.93, 0.93, 0.9, 1))
    pose = asset.stable_poses[0]
    for k, (visual, dx) in enumerate(((True, -0.065), (False, 0.065))):
        fragment = object_fragment(asset, visual=visual, model_name=f"view{k}")
        geoms = fragment.find_all("geom")
        for i, geom in enumerate(g for g in geoms if g.name.startswith("part_")):
            geom.group = 0 if not visual else 3
            geom.rgba = (*PALETTE[i % len(PALETTE)], 1.0)
        frame = root.attach(fragment)
        frame.pos = (dx, 0.0, pose.height)
        frame.quat = pose.quat
    return root


def render(asset: ObjectAsset, size: int) -> np.ndarray:
    physics = mjcf.Physics.from_mjcf_model(_scene(asset))
    model, data = physics.model.ptr, physics.data.ptr
    mujoco.mj_forward(model, data)
    camera = mujoco.MjvCamera()
    camera.lookat[:] = (0.0, 0.0, 0.04)
    camera.distance, camera.azimuth, camera.elevation = 0.3, 90.0, -28.0
    option = mujoco.MjvOption()
    option.geomgroup[:] = (1, 1, 0, 0, 0, 0)
    with make_renderer(model, size, 2 * size) as renderer:
        renderer.update_scene(data, camera, option)
        return renderer.render()


def contact_sheet(set_name: str, out: Path, tile: int = 150, columns: int = 4) -> None:
    objects = load_object_set(set_name)
    names = objects.names()
    rows = -(-len(names) // columns)
    label_h = 28
    sheet = Image.new("RGB", (columns * 2 * tile, rows * (tile + label_h)), "white")
    draw = ImageDraw.Draw(sheet)
    for k, name in enumerate(names):
        asset = objects[name]
        x, y = (k % columns) * 2 * tile, (k // columns) * (tile + label_h)
        sheet.paste(Image.fromarray(render(asset, tile)), (x, y + label_h))
        parts = asset.metadata["collision"]["part_count"]
        draw.text((x + 4, y + 2), name[:44], fill=(0, 0, 0))
        draw.text((x + 4, y + 14), f"{asset.split} | {parts} parts | {len(asset.stable_poses)} poses",
                  fill=SPLIT_COLOURS.get(asset.split, (0, 0, 0)))  # fmt: skip
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out)
    print(f"wrote {out} ({len(names)} objects)")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("set", help="object set name or folder")
    parser.add_argument("out", type=Path, help="PNG path")
    parser.add_argument("--tile", type=int, default=150, help="tile height, px")
    parser.add_argument("--columns", type=int, default=4)
    args = parser.parse_args()
    contact_sheet(args.set, args.out, args.tile, args.columns)
