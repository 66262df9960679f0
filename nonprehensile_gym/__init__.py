"""nonprehensile-gym: a benchmark for non-prehensile 6D object pose alignment.

    import gymnasium as gym
    import nonprehensile_gym  # noqa: F401  (optional where the package is installed)
    env = gym.make("PoseAlign6D-v0")

Modules, in the direction data flows:
    objects        the object library (procedural44, cube, imported housekeep44, any folder)
    arena, gripper the bin and the floating gripper (PyMJCF)
    scene          arena + gripper + object, compiled once per (object, scale)
    physics        named accessors of a compiled scene's state
    primitive      the poke primitive
    observation    ray-cast depth cameras and point-cloud processing
    reward         goal flow, success metric, reward
    geometry       rotation and pose maths
    config         TaskConfig: the task's options, one source of truth
    task           episodes: randomisation, goals, observation, reward, termination
    env            the Gymnasium adapter; suite: the dm_env adapter
    policies       a scripted planar pusher, the privileged search planner
"""

import ctypes
import importlib.util
import logging
import os
import sys
import warnings

_LOG = logging.getLogger(__name__)

HEADLESS_BACKENDS = ("egl", "osmesa")
"""OpenGL backends tried, in this order, when ``MUJOCO_GL`` is unset on a Linux machine
without a display."""

_LIBRARIES = {
    "egl": ("libEGL.so.1", "libEGL.so"),
    "osmesa": ("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so"),
}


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


def _choose_headless_gl() -> str | None:
    """Set ``MUJOCO_GL`` (read by MuJoCo and dm_control at import) and ``PYOPENGL_PLATFORM``
    (read by PyOpenGL, which MuJoCo's EGL and OSMesa contexts use) on a headless Linux
    machine where ``MUJOCO_GL`` is unset; their default there, GLFW, needs a display and
    aborts the first render. Returns the backend chosen, or None where nothing was changed:
    a non-empty ``MUJOCO_GL`` (the user's choice), a display, another OS (MuJoCo's defaults
    work there), or no usable backend.

    A ``PYOPENGL_PLATFORM`` of "egl" or "osmesa" set by the user decides the backend (the
    two variables must agree); another value leaves both alone.
    """
    if os.environ.get("MUJOCO_GL", "").strip():
        return None
    if not sys.platform.startswith("linux") or os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return None
    platform = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower()
    if platform and platform not in HEADLESS_BACKENDS:
        return None
    if importlib.util.find_spec("OpenGL") is None:  # both contexts are PyOpenGL's (mujoco depends on it)
        return None
    candidates = (platform,) if platform else HEADLESS_BACKENDS
    chosen = next((backend for backend in candidates if _usable(backend)), None)
    if chosen is None:
        missing = " or ".join(candidates)
        _LOG.warning("nonprehensile_gym: no display and no usable %s library: rendering will fail "
                     "(install libegl1 or libosmesa6, or set MUJOCO_GL)", missing)  # fmt: skip
        return None
    os.environ["MUJOCO_GL"] = chosen
    os.environ["PYOPENGL_PLATFORM"] = chosen
    late = ""
    if "mujoco" in sys.modules:  # it read MUJOCO_GL when imported
        late = "; mujoco was imported first and keeps GLFW: import nonprehensile_gym first or set MUJOCO_GL"
    _LOG.warning("nonprehensile_gym: MUJOCO_GL is unset and there is no display: "
                 "rendering with MUJOCO_GL=%s%s", chosen, late)  # fmt: skip
    return chosen


# before anything imports mujoco or dm_control, which fix their OpenGL backend at import
HEADLESS_GL = _choose_headless_gl()
"""The OpenGL backend this package chose for MuJoCo ("egl", "osmesa"), or None where it
left ``MUJOCO_GL`` alone (see ``_choose_headless_gl``)."""

# dm_control probes GLFW at import; on a headless machine that only means "no window",
# which this package never needs (observations are ray-cast; rendering uses EGL/OSMesa)
warnings.filterwarnings("ignore", message=r".*DISPLAY environment variable is missing.*")

from nonprehensile_gym.registration import ENV_IDS, register_envs  # noqa: E402

__version__ = "0.3.0"

register_envs()

_LAZY = {
    "suite": ("nonprehensile_gym.suite", None),
    "TaskConfig": ("nonprehensile_gym.config", "TaskConfig"),
    "PoseAlign6DEnv": ("nonprehensile_gym.env", "PoseAlign6DEnv"),
}


def __getattr__(name: str):
    # the simulator stack is imported on first use, so that `import nonprehensile_gym`
    # (which only registers the ids) stays cheap, yet `nonprehensile_gym.suite.load(...)`
    # works as written
    if name not in _LAZY:
        raise AttributeError(f"module 'nonprehensile_gym' has no attribute {name!r}")
    import importlib

    module_name, attribute = _LAZY[name]
    module = importlib.import_module(module_name)
    return module if attribute is None else getattr(module, attribute)


__all__ = ["ENV_IDS", "PoseAlign6DEnv", "TaskConfig", "register_envs", "suite", "__version__"]
