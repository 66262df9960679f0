"""The OpenGL context of MuJoCo's renderer on a machine without a display.

MuJoCo picks its OpenGL context when it is imported, from ``MUJOCO_GL``; unset, that is GLFW,
which needs a display and aborts the first render on a headless Linux machine. This package
does not set ``MUJOCO_GL`` (importing it changes nothing global): where MuJoCo's context is
GLFW's, ``MUJOCO_GL`` is unset and there is no display, the renderer is built with EGL's
context, or OSMesa's, when the first frame is rendered (``headless_backend``,
``rendering.FrameRenderer``), and the choice is logged once (logger ``nonprehensile_gym``,
level INFO). Setting ``MUJOCO_GL`` (egl, osmesa) before Python starts leaves the choice to
MuJoCo. A program (an agent, a script; never the library) may call ``prefer_headless_gl``
before MuJoCo is imported: MuJoCo and dm_control then start with the headless backend, and
dm_control's GLFW probe, which warns that DISPLAY is missing, does not run.
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib
import importlib.util
import logging
import os
import sys

_LOG = logging.getLogger("nonprehensile_gym")

HEADLESS_BACKENDS = ("egl", "osmesa")
"""OpenGL backends tried, in this order, on a Linux machine without a display."""

_LIBRARIES = {
    "egl": ("libEGL.so.1", "libEGL.so"),
    "osmesa": ("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so"),
}

_reported: set[str] = set()


def _load(backend: str):
    """The backend's shared library (ctypes), or None where none of its names loads."""
    for name in _LIBRARIES[backend]:
        try:
            return ctypes.CDLL(name)
        except OSError:
            continue
    return None


def _usable(backend: str) -> bool:
    """Whether MuJoCo's headless context of ``backend`` can be created here: its library
    loads and, for EGL, exposes at least one device (MuJoCo's EGL context opens a device
    display: a libEGL without a vendor driver has none)."""
    lib = _load(backend)
    if lib is None:
        return False
    if backend != "egl":
        return True
    get_proc = lib.eglGetProcAddress
    get_proc.restype, get_proc.argtypes = ctypes.c_void_p, [ctypes.c_char_p]
    address = get_proc(b"eglQueryDevicesEXT")
    if not address:
        return False
    signature = ctypes.CFUNCTYPE(ctypes.c_uint, ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(ctypes.c_int))
    count = ctypes.c_int(0)
    query = signature(address)
    return bool(query(0, None, ctypes.byref(count))) and count.value > 0


def headless() -> bool:
    """A Linux machine without an X or Wayland display."""
    display = os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    return sys.platform.startswith("linux") and not display


def headless_backend(mujoco_context: str) -> str | None:
    """The backend ("egl", "osmesa") the renderer must use instead of MuJoCo's context, whose
    module is ``mujoco_context`` (e.g. "mujoco.glfw"), or None where MuJoCo's stands: a context
    other than GLFW's, a display, another OS. A ``PYOPENGL_PLATFORM`` of "egl" or "osmesa" set
    by the user decides the backend (PyOpenGL reads it, and it must agree).

    Raises:
        RuntimeError: GLFW on a headless Linux machine that cannot be replaced: ``MUJOCO_GL``
            names it, ``PYOPENGL_PLATFORM`` names another platform, PyOpenGL is missing, or
            neither EGL nor OSMesa is usable.
    """
    if not mujoco_context.startswith("mujoco.glfw") or not headless():
        return None
    fix = "set MUJOCO_GL=egl (or osmesa) before starting Python"
    if os.environ.get("MUJOCO_GL", "").strip():
        raise RuntimeError(f"MUJOCO_GL={os.environ['MUJOCO_GL']} renders with GLFW, which needs a display, and there "
                           f"is none: {fix}")  # fmt: skip
    platform = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    if platform and platform not in HEADLESS_BACKENDS:
        raise RuntimeError(f"PYOPENGL_PLATFORM={platform} needs a display, and there is none: unset it or {fix}")
    if importlib.util.find_spec("OpenGL") is None:  # both contexts are PyOpenGL's (mujoco depends on it)
        raise RuntimeError(f"rendering without a display needs PyOpenGL: pip install PyOpenGL, or {fix}")
    candidates = (platform,) if platform else HEADLESS_BACKENDS
    chosen = next((backend for backend in candidates if _usable(backend)), None)
    if chosen is None:
        raise RuntimeError(f"no display and no usable {' or '.join(candidates)} library: install libegl1 or "
                           "libosmesa6, or set MUJOCO_GL")  # fmt: skip
    return chosen


def prefer_headless_gl() -> str | None:
    """Set ``MUJOCO_GL`` and ``PYOPENGL_PLATFORM`` to the headless backend (the one
    ``headless_backend`` would choose) on a Linux machine without a display where ``MUJOCO_GL``
    is unset and neither mujoco nor dm_control is imported yet (they read it at import). For
    programs: it changes the process's environment. Silent; returns the backend set, or None
    where nothing was changed (also where no headless backend is usable: the first frame then
    says why)."""
    if os.environ.get("MUJOCO_GL", "").strip() or "mujoco" in sys.modules or "dm_control" in sys.modules:
        return None
    try:
        backend = headless_backend("mujoco.glfw")
    except RuntimeError:
        return None
    if backend is not None:
        os.environ["MUJOCO_GL"] = os.environ["PYOPENGL_PLATFORM"] = backend
    return backend


@contextlib.contextmanager
def renderer_context(renderer_class: type):
    """Within it, ``renderer_class(...)`` (``mujoco.Renderer``) builds its OpenGL context with
    ``headless_backend``'s choice where there is one (reported once per process), else with
    MuJoCo's own."""
    gl_context = sys.modules[renderer_class.__module__].gl_context  # the module the renderer reads it from
    backend = headless_backend(getattr(gl_context.GLContext, "__module__", ""))
    if backend is None:
        yield
        return
    context = importlib.import_module(f"mujoco.{backend}").GLContext
    if backend not in _reported:
        _reported.add(backend)
        _LOG.info("nonprehensile_gym: no display and MUJOCO_GL unset: rendering with %s", backend.upper())
    mujoco_context, gl_context.GLContext = gl_context.GLContext, context
    try:
        yield
    finally:
        gl_context.GLContext = mujoco_context
