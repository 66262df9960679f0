"""Shared fixtures: the object sets under test.

``housekeep44`` is imported data (never committed): tests that need it skip with the
command that imports it when it is not on the search path.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from nonprehensile_gym.objects import available_sets, load_object_set

SHARED_HOUSEKEEP = (
    Path(os.environ["NONPREHENSILE_GYM_HOUSEKEEP_SOURCE"]) if os.environ.get("NONPREHENSILE_GYM_HOUSEKEEP_SOURCE") else None
)
"""The scanned source folder (meshes/, collision/, manifest.json) that ``build-housekeep44 --source DIR``
writes, named by $NONPREHENSILE_GYM_HOUSEKEEP_SOURCE; None where the variable is unset."""

BUILD_HOUSEKEEP = (
    "python -m nonprehensile_gym.objects build-housekeep44 --hacman HACMAN_CHECKOUT --hacmanpp HACMANPP_CHECKOUT"
    " --source DIR (see docs/object_sets.md)"
)

SET_NAMES = ("procedural44", "housekeep44")


def require_set(name: str):
    if name not in available_sets():
        pytest.skip(
            f"object set {name!r} is not imported; build it with: {BUILD_HOUSEKEEP} "
            f"(or set NONPREHENSILE_GYM_OBJECT_SETS to the folder holding it)"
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
    if SHARED_HOUSEKEEP is None or not (SHARED_HOUSEKEEP / "manifest.json").is_file():
        pytest.skip(f"no scanned source folder: write one with {BUILD_HOUSEKEEP}, "
                    f"then set NONPREHENSILE_GYM_HOUSEKEEP_SOURCE=DIR (now: {SHARED_HOUSEKEEP})")
    return SHARED_HOUSEKEEP


@pytest.fixture(scope="session")
def gl_available():
    """Skip unless MuJoCo can open an OpenGL context (EGL/OSMesa on a headless machine)."""
    import mujoco

    from nonprehensile_gym.rendering import make_renderer

    try:
        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='.1'/></worldbody></mujoco>")
        with make_renderer(model, 8, 8) as renderer:
            renderer.update_scene(mujoco.MjData(model))
            renderer.render()
    except Exception as e:  # any backend failure means: no rendering here
        pytest.skip(f"no OpenGL for MuJoCo's renderer (MUJOCO_GL={os.environ.get('MUJOCO_GL')}): {e}")
    return True


class CorruptAtStep(gym.Wrapper):
    """Test double: corrupts the simulation (a NaN object velocity) before step ``k`` of
    each episode, as a solver blow-up would."""

    def __init__(self, env, k: int):
        super().__init__(env)
        self.k, self.t = k, 0

    def reset(self, **kwargs):
        self.t = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        self.t += 1
        if self.t == self.k:
            self.env.unwrapped.task.physics.data.qvel[6] = np.nan
        return self.env.step(action)


# The agents are importable from the checkout (`agents.<name>`, pyproject's pytest pythonpath); the
# benchmarks' loader validates a name against the files in agents/.
from benchmarks.common import build_actor, load_agent  # noqa: E402, F401  (re-exported to the tests)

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


def train_resume_reload(agent, name: str, tmp_path: Path, checkpoint_every: int, **overrides) -> tuple[dict, dict]:
    """The end-to-end promise of every hybrid agent, in ``tmp_path``: a run with a checkpoint
    at ``checkpoint_every`` steps; a second run resumed from that checkpoint continues with
    exactly the losses the uninterrupted run had; the saved model reloads and evaluates on
    the cube set (train split only). Returns (the full run's result, the evaluation's
    results per split)."""
    import math
    import shutil

    import torch

    full = agent.train(small_args(agent, checkpoint_every=checkpoint_every, save_model=True, **overrides))
    run_dir = Path(full["run_dir"])
    model = run_dir / f"{name}.cleanrl_model"
    assert model.is_file() and (run_dir / "checkpoint.pt").is_file()
    losses = full["losses"]
    assert len(losses) >= 20 and all(math.isfinite(r["qf_loss"]) for r in losses)
    checkpoint = tmp_path / f"checkpoint_{checkpoint_every}.pt"
    shutil.copy(run_dir / "checkpoint.pt", checkpoint)
    resumed = agent.train(small_args(agent, resume=str(checkpoint), **overrides))
    at = torch.load(checkpoint, weights_only=False)["num_updates"]
    after = [r for r in losses if r["update"] > at]
    assert len(after) >= 5 and resumed["losses"] == after
    evaluated = agent.train(small_args(agent, load_model=str(model), eval_only=True))
    ((_, results),) = evaluated["eval"]
    assert list(results) == ["train"]  # the cube set has no unseen splits
    assert len(results["train"]["success"]) == 2 and results["train"]["objects"] == ["cube", "cube"]
    assert all(0.0 < d < 1.0 for d in results["train"]["distance"])
    return full, results


def assert_same_seed_same_losses(agent):
    """Two runs of one seed give identical losses, update by update; another seed does not."""
    args = small_args(agent, total_timesteps=100, learning_starts=50, utd=0.2)
    first, second = agent.train(args)["losses"], agent.train(args)["losses"]
    assert len(first) >= 8 and first == second
    other = agent.train(dataclasses.replace(args, seed=2))["losses"]
    assert other[0]["qf_loss"] != first[0]["qf_loss"]
