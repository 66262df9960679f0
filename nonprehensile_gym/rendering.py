"""RGB rendering (MuJoCo's OpenGL renderer) and saving episodes as GIF or MP4.

Rendering reads the simulation and never changes it: frames come from ``mjv_updateScene``
on the current data, and the goal ghost is a mocap body whose pose is set at every reset
whether or not anything is rendered. Needs an OpenGL backend: set ``MUJOCO_GL=egl`` (or
``osmesa``) on a machine without a display.
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path

import mujoco
import numpy as np

from nonprehensile_gym.arena import ARENA_GROUP, OVERVIEW_CAMERA
from nonprehensile_gym.gripper import GRIPPER_GROUP
from nonprehensile_gym.objects.mjcf import VISUAL_GROUP
from nonprehensile_gym.scene import GHOST_GROUP

SHOWN_GROUPS = (ARENA_GROUP, VISUAL_GROUP, GRIPPER_GROUP, GHOST_GROUP)


class FrameRenderer:
    """Renders a scene's ``overview`` camera (or any named camera) to (H, W, 3) uint8.

    Keeps one MuJoCo renderer per compiled model it has seen (a renderer is tied to a
    model's meshes and textures), at most ``max_models``.
    """

    def __init__(self, size: tuple[int, int] = (480, 640), max_models: int = 4):
        self.height, self.width = size
        self.max_models = max_models
        self._renderers: OrderedDict[int, mujoco.Renderer] = OrderedDict()
        self._option = mujoco.MjvOption()
        self._option.geomgroup[:] = [int(g in SHOWN_GROUPS) for g in range(6)]

    def render(self, physics, camera: str = OVERVIEW_CAMERA) -> np.ndarray:
        model = physics.model.ptr
        key = id(model)
        if key not in self._renderers:
            self._renderers[key] = mujoco.Renderer(model, self.height, self.width)
            while len(self._renderers) > self.max_models:
                self._renderers.popitem(last=False)[1].close()
        self._renderers.move_to_end(key)
        renderer = self._renderers[key]
        renderer.update_scene(physics.data.ptr, camera=camera, scene_option=self._option)
        return renderer.render().copy()

    def close(self) -> None:
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()


def save_video(frames: list[np.ndarray], path: str | Path, fps: float = 2.0) -> Path:
    """Save (H, W, 3) uint8 frames as a GIF (Pillow) or, for .mp4, with imageio.

    Raises:
        ValueError: no frames, or an unknown suffix (allowed: .gif, .mp4).
        ImportError: Pillow (GIF) or imageio (MP4) missing: the `video` extra.
    """
    path = Path(path)
    if not frames:
        raise ValueError("frames: empty")
    if path.suffix.lower() == ".gif":
        Image = _optional("PIL.Image", "Pillow")

        images = [Image.fromarray(np.asarray(f)) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    elif path.suffix.lower() == ".mp4":
        imageio = _optional("imageio.v2", "imageio")

        imageio.mimsave(path, [np.asarray(f) for f in frames], fps=fps)
    else:
        raise ValueError(f"path: unknown suffix {path.suffix!r}; allowed: ['.gif', '.mp4']")
    return path


def _optional(module: str, package: str):
    """Import a module of the ``video`` extra, or say how to install it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise ImportError(f"saving videos needs {package}: pip install \"nonprehensile-gym[video]\"") from e
