"""Rendering: headless by default (EGL, or OSMesa, chosen at the first frame where there is no display),
a hand that is drawn only (the physics of every episode unchanged, bit for bit), a render
camera that frames the bin, and an episode recorder that writes the frames it reports."""

from __future__ import annotations

import hashlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from dm_control import mjcf

import nonprehensile_gym
from nonprehensile_gym import opengl, scene
from nonprehensile_gym.arena import BIN_CENTER, BIN_SIZE, CAMERAS, bin_arena
from nonprehensile_gym.gripper import FINGER_GEOMS, GRIPPER_GROUP, HOME, gripper
from nonprehensile_gym.objects import load_object_set
from nonprehensile_gym.rendering import (
    SHOWN_GROUPS,
    FrameRenderer,
    make_renderer,
    render_camera,
    video_frame_count,
)
from nonprehensile_gym.task import WALL_MARGIN

REPO = Path(__file__).resolve().parents[1]

GL_VARIABLES = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY", "WAYLAND_DISPLAY")
"""What decides the OpenGL backend; a fresh headless interpreter has none of them."""

SMALL = dict(num_points=16, camera_resolution=24, render_size=(48, 64))
"""Small observations and frames: the checks below do not depend on their size."""


def headless_env(**extra: str) -> dict:
    """This process's environment without a display or any OpenGL choice, plus ``extra``."""
    env = {k: v for k, v in os.environ.items() if k not in GL_VARIABLES}
    return {**env, **extra}


def run_python(code: str, env: dict, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *(["-c", code] if code else []), *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=600)  # fmt: skip


# ---------------------------------------------------------------------- the OpenGL backend
SILENT_IMPORT = """
import io, json, logging, os, sys, warnings
import gymnasium  # the registry's own import sets warning filters of its own
before = dict(filters=[str(f) for f in warnings.filters], environ=dict(os.environ),
              handlers=[str(h) for h in logging.getLogger().handlers], level=logging.getLogger().level)
out, err = sys.stdout, sys.stderr
sys.stdout, sys.stderr = io.StringIO(), io.StringIO()
import nonprehensile_gym
printed = sys.stdout.getvalue() + sys.stderr.getvalue()
sys.stdout, sys.stderr = out, err
after = dict(filters=[str(f) for f in warnings.filters], environ=dict(os.environ),
             handlers=[str(h) for h in logging.getLogger().handlers], level=logging.getLogger().level)
print(json.dumps(dict(printed=printed, same=before == after, ids=len(nonprehensile_gym.ENV_IDS),
                      registered=all(i in __import__("gymnasium").registry for i in nonprehensile_gym.ENV_IDS),
                      mujoco="mujoco" in sys.modules)))
"""


@pytest.mark.parametrize("variables", [{}, {"MUJOCO_GL": "egl"}, {"DISPLAY": ":0"}])
def test_importing_the_package_prints_nothing_and_changes_nothing_but_the_registry(variables):
    """A fresh interpreter with Gymnasium imported: ``import nonprehensile_gym`` writes nothing,
    leaves the warning filters, the environment variables and the root logger as they were,
    registers every id and imports no simulator."""
    out = run_python(SILENT_IMPORT, headless_env(**variables))
    assert out.returncode == 0 and out.stderr == "", out.stderr[-3000:]
    said = json.loads(out.stdout)
    assert said == {"printed": "", "same": True, "ids": len(nonprehensile_gym.ENV_IDS), "registered": True,
                    "mujoco": False}


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the headless default is Linux's")
def test_check_env_with_rendering_passes_headless_for_every_id(gl_available):
    """A fresh interpreter with no MUJOCO_GL, PYOPENGL_PLATFORM or display: every id passes
    Gymnasium's checker, rendering included; the first frame picks a headless backend and says so
    once (logging, INFO); MUJOCO_GL stays unset."""
    code = (
        "import logging, os\n"
        "logging.basicConfig(level=logging.INFO, format='%(name)s %(message)s')\n"
        "import gymnasium as gym\n"
        "from gymnasium.utils.env_checker import check_env\n"
        "import nonprehensile_gym\n"
        "for env_id in nonprehensile_gym.ENV_IDS:\n"
        f"    env = gym.make(env_id, render_mode='rgb_array', **{SMALL!r})\n"
        "    check_env(env.unwrapped)\n"
        "    env.reset(seed=0)\n"
        "    frame = env.render()\n"
        "    assert frame.shape == (48, 64, 3) and frame.std() > 0, env_id\n"
        "    env.close()\n"
        "print(os.environ.get('MUJOCO_GL'))\n"
    )
    out = run_python(code, headless_env())
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.split()[-1] == "None"
    said = [line for line in out.stderr.splitlines() if line.startswith("nonprehensile_gym ")]
    assert len(said) == 1 and re.search(r"rendering with (EGL|OSMESA)$", said[0]), said


@pytest.mark.parametrize("value", ["osmesa", "glfw", "disable"])
def test_an_explicit_mujoco_gl_is_kept(value):
    code = (
        "import os, nonprehensile_gym, nonprehensile_rl\n"
        "print(os.environ['MUJOCO_GL'], os.environ.get('PYOPENGL_PLATFORM'))\n"
    )
    out = run_python(code, headless_env(MUJOCO_GL=value))
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.split() == [value, "None"]
    assert out.stderr == ""


def test_a_program_starts_mujoco_headless_and_quietly():
    """``nonprehensile_rl`` (the programs' library) sets MUJOCO_GL before MuJoCo is imported, so that
    dm_control's GLFW probe neither runs nor warns; an agent's --help prints its usage only."""
    code = "import os, nonprehensile_rl, dm_control.mjcf; print(os.environ.get('MUJOCO_GL'))"
    out = run_python(code, headless_env())
    assert out.returncode == 0 and out.stderr == "", out.stderr[-3000:]
    assert out.stdout.split() in (["egl"], ["osmesa"], ["None"])
    out = run_python("", headless_env(), "agents/hysac.py", "--help")
    assert out.returncode == 0 and out.stderr == "", out.stderr[-3000:]


def _choose(monkeypatch, usable=("egl", "osmesa"), platform="linux", context="mujoco.glfw", **variables):
    """The backend rendering chooses for MuJoCo's context module ``context``, with these variables
    set (the others unset) and these backends usable; the RuntimeError's message where it refuses."""
    for name in GL_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    for name, value in variables.items():
        monkeypatch.setenv(name, value)
    monkeypatch.setattr(sys, "platform", platform)
    monkeypatch.setattr(opengl, "_usable", lambda backend: backend in usable)
    before = dict(os.environ)
    try:
        chosen = opengl.headless_backend(context)
    except RuntimeError as e:
        chosen = str(e)
    assert dict(os.environ) == before  # the choice changes no variable
    return chosen


def test_the_backend_choice(monkeypatch):
    assert _choose(monkeypatch) == "egl"
    assert _choose(monkeypatch, usable=("osmesa",)) == "osmesa"  # EGL cannot be loaded
    assert _choose(monkeypatch, PYOPENGL_PLATFORM="osmesa") == "osmesa"  # the two agree
    assert _choose(monkeypatch, MUJOCO_GL=" ") == "egl"  # blank is unset
    # MuJoCo's choice stands: another context (MUJOCO_GL=egl), a display, macOS and Windows
    assert _choose(monkeypatch, context="mujoco.egl", MUJOCO_GL="egl") is None
    assert _choose(monkeypatch, DISPLAY=":0") is None
    assert _choose(monkeypatch, WAYLAND_DISPLAY="wayland-0") is None
    assert _choose(monkeypatch, platform="darwin") is None
    assert _choose(monkeypatch, platform="win32") is None
    # GLFW without a display that cannot be replaced: the reason and the fix
    assert "MUJOCO_GL=glfw renders with GLFW" in _choose(monkeypatch, MUJOCO_GL="glfw")
    assert "PYOPENGL_PLATFORM=x11 needs a display" in _choose(monkeypatch, PYOPENGL_PLATFORM="x11")
    assert "no usable egl or osmesa library" in _choose(monkeypatch, usable=())


# ---------------------------------------------------------------------- the hand is drawn only
def _without_hand_visuals() -> mjcf.RootElement:
    """The gripper with its drawn-only geoms removed: what the physics may depend on."""
    root = gripper()
    for geom in root.find_all("geom"):
        if geom.contype == 0 and geom.conaffinity == 0:
            geom.remove()
    return root


def _compiled(make_gripper) -> mujoco.MjModel:
    asset = load_object_set("procedural44")["mug_00"]
    original = scene.gripper
    scene.gripper = make_gripper
    try:
        return mjcf.Physics.from_mjcf_model(scene.scene_model(asset, 1.0)).model.ptr
    finally:
        scene.gripper = original


def test_the_hand_visuals_have_no_mass_and_collide_with_nothing():
    hand = gripper()
    drawn = [g for g in hand.find_all("geom") if g.name not in FINGER_GEOMS]
    assert len(drawn) >= 8  # palm and its rounded ends, two fingers, two pads, flange, wrist
    assert all(g.contype == g.conaffinity == g.mass == 0 and g.group == GRIPPER_GROUP for g in drawn)
    assert GRIPPER_GROUP in SHOWN_GROUPS
    full, bare = _compiled(gripper), _compiled(_without_hand_visuals)
    assert full.ngeom == bare.ngeom + len(drawn) and full.nbody == bare.nbody
    for name in ("body_mass", "body_inertia", "body_ipos", "body_iquat", "body_subtreemass", "dof_invweight0",
                 "body_invweight0", "actuator_acc0", "actuator_gainprm", "actuator_biasprm"):  # fmt: skip
        assert np.array_equal(getattr(full, name), getattr(bare, name)), name
    assert full.stat.meaninertia == bare.stat.meaninertia

    def colliding(m: mujoco.MjModel) -> dict:
        ids = np.flatnonzero((m.geom_contype != 0) | (m.geom_conaffinity != 0))
        names = [m.geom(i).name for i in ids]
        fields = ("type", "size", "pos", "quat", "contype", "conaffinity", "condim", "friction", "solref",
                  "solimp", "margin", "gap", "priority", "rbound", "aabb", "dataid")  # fmt: skip
        return {"names": names, "body": [m.body(m.geom_bodyid[i]).name for i in ids],
                **{f: getattr(m, f"geom_{f}")[ids] for f in fields}}  # fmt: skip

    a, b = colliding(full), colliding(bare)
    assert a["names"] == b["names"] and a["body"] == b["body"]
    assert all(np.array_equal(a[k], b[k]) for k in a if k not in ("names", "body"))


ACTIONS = [
    {"location": 0, "motion": np.array([1.0, 0.0, 0.0], np.float32)},
    {"location": 137, "motion": np.array([-0.5, 0.8, 0.1], np.float32)},
    {"location": 311, "motion": np.array([0.2, -1.0, -0.3], np.float32)},
]
"""Fixed actions (they do not depend on the episode, so two runs can be compared)."""


def _feed(h, value) -> None:
    if isinstance(value, dict):
        for key in sorted(value):
            h.update(key.encode())
            _feed(h, value[key])
    elif isinstance(value, np.ndarray):
        h.update(str(value.dtype).encode() + str(value.shape).encode() + value.tobytes())
    else:
        h.update(repr(value).encode())


def episode_digest(env_id: str) -> tuple[str, int]:
    """(SHA-256 of every byte of reset(seed=0) and three fixed steps: observations, rewards,
    flags, infos and the simulation state after each; the model's geom count)."""
    env = gym.make(env_id)
    h = hashlib.sha256()
    obs, info = env.reset(seed=0)
    data = env.unwrapped.task.physics.data  # the reset's scene
    for part in (obs, info, data.qpos.copy()):
        _feed(h, part)
    for action in ACTIONS:
        out = env.step(action)
        for part in (*out, data.qpos.copy(), data.qvel.copy()):
            _feed(h, part)
        if out[2] or out[3]:
            break
    ngeom = env.unwrapped.task.physics.model.ngeom
    env.close()
    return h.hexdigest(), ngeom


@pytest.mark.parametrize("env_id", ["PoseAlignCubePlanar-v0", "PoseAlign6D-v0"])
def test_episodes_are_bit_identical_without_the_hand_visuals(env_id, monkeypatch):
    """The drawn hand changes no number of an episode: the same seed and actions give the same
    bytes with the hand's visual geoms removed from the model."""
    (with_hand, ngeom), drawn = episode_digest(env_id), len(gripper().find_all("geom")) - len(FINGER_GEOMS)
    monkeypatch.setattr(scene, "gripper", _without_hand_visuals)
    scene._compiled.cache_clear()  # compiled scenes are cached per process
    try:
        without, bare_ngeom = episode_digest(env_id)
    finally:
        monkeypatch.undo()
        scene._compiled.cache_clear()
    assert bare_ngeom == ngeom - drawn  # the episode ran on the bare model
    assert with_hand == without


# ---------------------------------------------------------------------- what a frame shows
class _Segmenter:
    """Counts the pixels of given geoms in frames of the render camera (segmentation
    rendering; the goal ghost, which the object may lie behind, not drawn)."""

    def __init__(self, physics, size=(360, 480)):
        self.physics = physics
        self.renderer = make_renderer(physics.model.ptr, *size)
        self.renderer.enable_segmentation_rendering()
        self.option = mujoco.MjvOption()
        self.option.geomgroup[:] = [int(g in SHOWN_GROUPS and g != scene.GHOST_GROUP) for g in range(6)]

    def fraction(self, geom_ids) -> float:
        self.renderer.update_scene(self.physics.data.ptr, camera=render_camera(), scene_option=self.option)
        seg = self.renderer.render()
        return float((np.isin(seg[..., 0], geom_ids) & (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM))).mean())


def test_the_render_camera_frames_the_object_wherever_it_lies(gl_available):
    """A 10 cm cube covers over 3 % of a frame anywhere an episode can place it (the corners of
    its reachable floor too), the depth cameras stay where the task puts them, and the hand is
    drawn beside the object but not while parked above the bin (out of view, only its shadow
    would show)."""
    env = gym.make("PoseAlignCubePlanar-v0", scales=(1.0,), num_points=32, camera_resolution=32)
    env.reset(seed=0)
    physics = env.unwrapped.task.physics
    model = physics.model.ptr
    reference = mjcf.Physics.from_mjcf_model(bin_arena()).model
    for name in CAMERAS:
        for field in ("cam_pos", "cam_quat", "cam_fovy"):
            here, there = getattr(model, field), getattr(reference, field)
            assert np.array_equal(here[model.camera(name).id], there[reference.camera(name).id]), name
    cube = [physics.visual_geom]
    hand = [i for i in range(model.ngeom) if model.geom(i).name.startswith(scene.GRIPPER_MODEL + "/")]
    quaternion, z = physics.object_quaternion(), physics.object_position()[2]
    radius = np.linalg.norm(env.unwrapped.task.episode.surface_points, axis=1).max()
    reach = BIN_SIZE / 2 - radius - WALL_MARGIN  # how far from the centre an episode places it
    segmenter = _Segmenter(physics)
    for sx in (-1, 0, 1):
        for sy in (-1, 0, 1):
            physics.set_object_pose((*(BIN_CENTER[:2] + reach * (sx, sy)), z), quaternion)
            assert segmenter.fraction(cube) > 0.03, (sx, sy)
    physics.teleport_gripper(physics.object_position() + (0.0, -0.08, 0.0))
    assert segmenter.fraction(hand) > 0.005
    segmenter.renderer.close()
    renderer = FrameRenderer((72, 96))
    physics.teleport_gripper(HOME)
    parked = renderer.render(physics)
    physics.teleport_gripper(HOME + (0.0, 0.0, 0.02))
    above = renderer.render(physics)  # drawn: the top light throws its shadow into the bin
    assert parked.shape == (72, 96, 3) and parked.std() > 0 and not np.array_equal(parked, above)
    renderer.close()


# ---------------------------------------------------------------------- the episode recorder
def test_record_episode_help_shows_runnable_examples():
    out = run_python("", headless_env(MUJOCO_GL="disable"), "scripts/record_episode.py", "--help")
    assert out.returncode == 0, out.stderr[-3000:]
    assert "hacman.cleanrl_model \\\n        --split unseen_category" in out.stdout


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the headless default is Linux's")
def test_record_episode_writes_the_frames_it_prints_headless(tmp_path, gl_available):
    out_path = tmp_path / "episode.gif"
    command = ["scripts/record_episode.py", "--env-id", "PoseAlignCubePlanar-v0", "--policy", "scripted",
               "--size", "60", "80", "--fps", "4", "--out", str(out_path)]  # fmt: skip
    out = run_python("", headless_env(), *command)
    assert out.returncode == 0, out.stderr[-3000:]
    printed = re.search(r"episode\.gif: (\d+) frames \((\d+) rendered\)", out.stdout)
    assert printed, out.stdout
    from PIL import Image

    with Image.open(out_path) as gif:
        assert gif.size == (80, 60)
        assert int(printed.group(1)) == gif.n_frames == video_frame_count(out_path) <= int(printed.group(2))
