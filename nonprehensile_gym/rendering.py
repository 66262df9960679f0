"""RGB rendering (MuJoCo's OpenGL renderer) and saving episodes as GIF or MP4.

Rendering reads the simulation and never changes it: frames come from ``mjv_updateScene``
on the current data, and the goal ghost is a mocap body whose pose is set at every reset
whether or not anything is rendered. Needs an OpenGL backend: on a Linux machine without a
display the first frame builds the renderer with EGL's context, or OSMesa's, unless
``MUJOCO_GL`` is set (``opengl``).

Frames are taken by the render camera ``RENDER_VIEW`` (a free camera close to the bin,
framing its floor), not by the depth cameras of the observation, which rendering never moves.
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path

import mujoco
import numpy as np

from nonprehensile_gym.arena import ARENA_GROUP, BIN_CENTER
from nonprehensile_gym.gripper import GRIPPER_GROUP, HOME
from nonprehensile_gym.objects.mjcf import VISUAL_GROUP
from nonprehensile_gym.opengl import renderer_context
from nonprehensile_gym.scene import GHOST_BODY, GHOST_GROUP

SHOWN_GROUPS = (ARENA_GROUP, VISUAL_GROUP, GRIPPER_GROUP, GHOST_GROUP)

RENDER_VIEW = {
    "lookat": (BIN_CENTER[0] + 0.015, BIN_CENTER[1] - 0.01, BIN_CENTER[2] + 0.035),
    "distance": 0.63,
    "azimuth": 160.0,
    "elevation": -55.0,
}
"""The render camera (a MuJoCo free camera): the point it looks at (world, m), its distance
from there (m), azimuth and elevation (deg). It looks from in front of the bin (its +x side,
facing the robot's base), 20 deg round towards -y, steeply enough that the walls hide little
of the floor, at a point 3.5 cm above the floor (the objects' middle, so that an object at a
wall and the hand above it stay in view), and so close that the floor fills a 4:3 frame: a
10 cm cube spans about a fifth of the frame's width and a third of its height wherever it
lies. Named cameras of the scene (the depth cameras, ``arena.OVERVIEW_CAMERA``) are untouched
and can still be rendered."""

DEFAULT_SIZE = (360, 480)
"""Default frame (height, width) of the episode recorder, px (a GIF stays small)."""

PARKED_TOLERANCE = 0.01
"""A gripper whose fingertip is this close to ``HOME`` (m) is parked: it is not drawn (it is
out of view there, but the top light would throw its shadow into the bin)."""

GHOST_LIFT = 0.001
"""The goal ghost is drawn this much (m) nearer the camera than it is: where the object
reaches its goal, their coincident faces would otherwise flicker in stripes (z-fighting)."""


def make_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    """``mujoco.Renderer(model, height, width)``, with EGL's or OSMesa's OpenGL context on a
    Linux machine without a display where MuJoCo's would be GLFW's (``opengl``)."""
    with renderer_context(mujoco.Renderer):
        return mujoco.Renderer(model, height, width)


def render_camera(**overrides) -> mujoco.MjvCamera:
    """The free camera of ``RENDER_VIEW`` (keys of ``overrides`` replace its entries)."""
    view = {**RENDER_VIEW, **overrides}
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.lookat[:] = view["lookat"]
    camera.distance, camera.azimuth, camera.elevation = view["distance"], view["azimuth"], view["elevation"]
    return camera


class FrameRenderer:
    """Renders a scene to (H, W, 3) uint8 frames: by default from ``RENDER_VIEW``.

    Keeps one MuJoCo renderer per compiled model it has seen (a renderer is tied to a
    model's meshes and textures), at most ``max_models``. ``size`` (H, W), px, is at most
    (480, 640) (the scene's offscreen buffer). A parked gripper is not drawn
    (``PARKED_TOLERANCE``) and the goal ghost is drawn ``GHOST_LIFT`` nearer the camera: both
    in the drawn scene only.
    """

    def __init__(self, size: tuple[int, int] = (480, 640), max_models: int = 4):
        self.height, self.width = size
        self.max_models = max_models
        self._renderers: OrderedDict[int, mujoco.Renderer] = OrderedDict()
        self._option = mujoco.MjvOption()
        self._option.geomgroup[:] = [int(g in SHOWN_GROUPS) for g in range(6)]
        self._camera = render_camera()

    def render(self, physics, camera: str | mujoco.MjvCamera | None = None) -> np.ndarray:
        """The frame (H, W, 3) uint8 of ``physics``'s current state, from ``camera``: a named
        camera of the scene (e.g. ``arena.OVERVIEW_CAMERA``), a ``mujoco.MjvCamera``, or
        None for ``RENDER_VIEW``."""
        if camera is None:
            camera = self._camera
        model = physics.model.ptr
        key = id(model)
        if key not in self._renderers:
            self._renderers[key] = make_renderer(model, self.height, self.width)
            while len(self._renderers) > self.max_models:
                self._renderers.popitem(last=False)[1].close()
        self._renderers.move_to_end(key)
        renderer = self._renderers[key]
        tcp = getattr(physics, "tcp_position", None)
        parked = tcp is not None and float(np.linalg.norm(tcp() - HOME)) < PARKED_TOLERANCE
        self._option.geomgroup[GRIPPER_GROUP] = int(not parked)
        renderer.update_scene(physics.data.ptr, camera=camera, scene_option=self._option)
        _lift_ghost(renderer.scene, mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, GHOST_BODY))
        return renderer.render().copy()

    def close(self) -> None:
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()


def _lift_ghost(scene: mujoco.MjvScene, ghost: int) -> None:
    """Move the ghost geom ``ghost`` (geom id; -1: none) of an updated scene ``GHOST_LIFT``
    towards the viewer (the scene only: the model and the data stay as they are)."""
    if ghost < 0:
        return
    eye = np.mean([scene.camera[i].pos for i in range(2)], axis=0)  # mono renders from the eyes' mean
    for i in range(scene.ngeom):
        geom = scene.geoms[i]
        if geom.objtype == mujoco.mjtObj.mjOBJ_GEOM and geom.objid == ghost:
            towards = eye - geom.pos
            geom.pos[:] = geom.pos + GHOST_LIFT * towards / max(float(np.linalg.norm(towards)), 1e-9)


def save_video(frames: list[np.ndarray], path: str | Path, fps: float = 2.0) -> Path:
    """Save (H, W, 3) uint8 frames as a GIF (Pillow; one palette of 256 colours for all
    frames) or, for .mp4, with imageio; ``fps``: frames per second of playback.
    :func:`video_frame_count` says how many frames the file holds.

    Raises:
        ValueError: no frames, or an unknown suffix (allowed: .gif, .mp4).
        ImportError: Pillow (GIF) or imageio (MP4) missing: the `video` extra.
    """
    path = Path(path)
    if not frames:
        raise ValueError("frames: empty")
    if path.suffix.lower() == ".gif":
        Image = _optional("PIL.Image", "Pillow")

        images = _paletted(Image, frames)
        images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    elif path.suffix.lower() == ".mp4":
        imageio = _optional("imageio.v2", "imageio")

        imageio.mimsave(path, [np.asarray(f) for f in frames], fps=fps)
    else:
        raise ValueError(f"path: unknown suffix {path.suffix!r}; allowed: ['.gif', '.mp4']")
    return path


PALETTE_SAMPLE = 16
"""Frames (evenly spaced) from which a GIF's one palette of 256 colours is chosen."""


def _paletted(Image, frames: list[np.ndarray]) -> list:
    """The frames as palette images sharing one palette (median cut over a sample of the
    frames, no dithering): a colour stays the same from frame to frame instead of flickering,
    and the GIF compresses to about a quarter of per-frame palettes' size."""
    picks = np.linspace(0, len(frames) - 1, min(PALETTE_SAMPLE, len(frames))).round().astype(int)
    sample = Image.fromarray(np.concatenate([np.asarray(frames[i]) for i in picks], axis=0))
    palette = sample.quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    no_dither = Image.Dither.NONE
    return [Image.fromarray(np.asarray(f)).quantize(palette=palette, dither=no_dither) for f in frames]


def video_frame_count(path: str | Path) -> int:
    """Frames stored in a video written by :func:`save_video`. A GIF can hold fewer frames
    than were passed: Pillow merges consecutive frames that are identical after colour
    quantisation into one frame shown for their summed duration (the playback time stays)."""
    path = Path(path)
    if path.suffix.lower() == ".gif":
        with _optional("PIL.Image", "Pillow").open(path) as image:
            return int(image.n_frames)
    with _optional("imageio.v2", "imageio").get_reader(path) as reader:
        return int(reader.count_frames())


def _optional(module: str, package: str):
    """Import a module of the ``video`` extra, or say how to install it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise ImportError(f"saving videos needs {package}: pip install \"nonprehensile-gym[video]\"") from e
