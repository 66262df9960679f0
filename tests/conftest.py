"""Shared fixtures: the object sets under test.

``housekeep44`` is imported data (never committed): tests that need it skip with the
command that imports it when it is not on the search path.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import os
import sys
from pathlib import Path

import pytest

from nonprehensile_gym.objects import available_sets, load_object_set

os.environ.setdefault("MUJOCO_GL", "egl")

SHARED_HOUSEKEEP = Path(__file__).resolve().parents[2] / "shared" / "housekeep44"
"""The scanned source set beside the checkout (read-only), if this machine has it."""

SET_NAMES = ("procedural44", "housekeep44")


def require_set(name: str):
    if name not in available_sets():
        pytest.skip(
            f"object set {name!r} is not imported; run: python -m nonprehensile_gym.objects import "
            f"{SHARED_HOUSEKEEP} (or set NONPREHENSILE_GYM_OBJECT_SETS to the folder holding it)"
        )
    return load_object_set(name)


@pytest.fixture(params=SET_NAMES, scope="session")
def object_set(request):
    return require_set(request.param)


@pytest.fixture(scope="session")
def procedural44():
    return load_object_set("procedural44")


@pytest.fixture(scope="session")
def housekeep_source() -> Path:
    if not (SHARED_HOUSEKEEP / "manifest.json").is_file():
        pytest.skip(f"the scanned source set is not at {SHARED_HOUSEKEEP}")
    return SHARED_HOUSEKEEP


@pytest.fixture(scope="session")
def gl_available():
    """Skip unless MuJoCo can open an OpenGL context (EGL/OSMesa on a headless machine)."""
    import mujoco

    try:
        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='.1'/></worldbody></mujoco>")
        with mujoco.Renderer(model, 8, 8) as renderer:
            renderer.update_scene(mujoco.MjData(model))
            renderer.render()
    except Exception as e:  # any backend failure means: no rendering here
        pytest.skip(f"no OpenGL for MuJoCo's renderer (MUJOCO_GL={os.environ.get('MUJOCO_GL')}): {e}")
    return True


AGENTS = Path(__file__).resolve().parents[1] / "agents"
"""The single-file agents (scripts, not a package): tests load them by path."""


def load_agent(name: str):
    """The module of ``agents/<name>.py``, loaded once per process."""
    if f"agent_{name}" in sys.modules:
        return sys.modules[f"agent_{name}"]
    spec = importlib.util.spec_from_file_location(f"agent_{name}", AGENTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up here
    spec.loader.exec_module(module)
    return module


AGENT_TEST_POINTS = 64
"""Object points (and background points) of the agents' CPU test setting."""


def small_args(agent, **overrides):
    """The CPU test setting of a hybrid agent: tiny net, few points, a short run with little
    warm-up."""
    kw = {
        "env_id": "PoseAlignCubePlanar-v0",
        "net": "tiny",
        "num_points": AGENT_TEST_POINTS,
        "camera_resolution": 64,
        "total_timesteps": 160,
        "learning_starts": 60,
        "utd": 0.25,
        "batch_size": 16,
        "eval_every": 0,
        "eval_episodes": 2,
        "log_every": 5,
        "torch_threads": 1,
        "cuda": False,
    }
    kw.update(overrides)
    return dataclasses.replace(agent.Args(), **kw)

