"""Determinism is a promise: the same seed and actions give the same episode, bit for bit,
in one process, across environment instances and across processes."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from nonprehensile_gym.env import PoseAlign6DEnv

REPO = Path(__file__).resolve().parents[1]
SEED = 7
STEPS = 4


def fixed_actions(num_points: int = 400, steps: int = STEPS) -> list[dict]:
    """Actions that do not depend on the episode (so two runs can be compared)."""
    rng = np.random.default_rng(1234)
    return [
        {"location": int(rng.integers(num_points)), "motion": rng.uniform(-1, 1, 3).astype(np.float32)}
        for _ in range(steps)
    ]


def _feed(h, value) -> None:
    if isinstance(value, dict):
        for key in sorted(value):
            h.update(key.encode())
            _feed(h, value[key])
    elif isinstance(value, np.ndarray):
        h.update(str(value.dtype).encode() + str(value.shape).encode() + value.tobytes())
    else:
        h.update(repr(value).encode())


def record(env: PoseAlign6DEnv, seed: int = SEED, actions: list[dict] | None = None, render: bool = False):
    """Every byte of an episode: observations, rewards, flags, infos (and frames if asked)."""
    transcript = []
    obs, info = env.reset(seed=seed)
    transcript.append((obs, info))
    for action in actions or fixed_actions():
        out = env.step(action)
        transcript.append(out)
        if render:
            env.render()
        if out[2] or out[3]:
            break
    return transcript


def digest(transcript) -> str:
    h = hashlib.sha256()
    for item in transcript:
        for part in item:
            _feed(h, part)
    return h.hexdigest()


@pytest.fixture(scope="module")
def reference_digest():
    return digest(record(PoseAlign6DEnv(goal="6d")))


def test_two_instances_give_identical_episodes(reference_digest):
    a, b = PoseAlign6DEnv(), PoseAlign6DEnv()
    assert digest(record(a)) == reference_digest
    assert digest(record(b)) == reference_digest


def test_interleaved_instances_do_not_share_state():
    """Two environments stepped alternately on the same object never see each other."""
    kwargs = dict(objects=["mug_00"], scales=(1.0,))
    a, b, c = PoseAlign6DEnv(**kwargs), PoseAlign6DEnv(**kwargs), PoseAlign6DEnv(**kwargs)
    ta, tb = [a.reset(seed=1)], [b.reset(seed=1)]
    for action in fixed_actions():
        ta.append(a.step(action))
        tb.append(b.step(action))
    assert digest(ta) == digest(tb) == digest(record(c, seed=1))


def test_reset_with_a_seed_after_any_history_reproduces_the_episode(reference_digest):
    env = PoseAlign6DEnv()
    env.reset(seed=99)
    for action in fixed_actions(steps=2):
        env.step(action)
    record(env, seed=3)
    assert digest(record(env)) == reference_digest


NOISY = {"goal": "6d", "depth_noise": {"depth_std": 0.002, "dropout": 0.1}, "include_normals": True}


@pytest.mark.slow
@pytest.mark.parametrize("kwargs", [{"goal": "6d"}, NOISY], ids=["clean", "noisy_with_normals"])
def test_episodes_are_identical_across_processes(kwargs):
    """Fresh interpreters with different hash seeds (set iteration order, str hashes) give this
    process's episode, also with depth noise and normals in the observation."""
    here = digest(record(PoseAlign6DEnv(**kwargs)))
    code = (
        "import sys; sys.path.insert(0, %r)\n"
        "from test_determinism import record, digest\n"
        "from nonprehensile_gym.env import PoseAlign6DEnv\n"
        "print(digest(record(PoseAlign6DEnv(**%r))))\n"
    ) % (str(REPO / "tests"), kwargs)
    for hash_seed in ("1", "2"):
        env = dict(os.environ, PYTHONHASHSEED=hash_seed)
        out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, cwd=REPO, env=env)
        assert out.stdout.strip().splitlines()[-1] == here


def test_different_seeds_give_different_episodes(reference_digest):
    assert digest(record(PoseAlign6DEnv(), seed=SEED + 1)) != reference_digest


def test_noisy_observations_are_deterministic_too():
    noise = {"depth_std": 0.002, "dropout": 0.1}
    a = record(PoseAlign6DEnv(depth_noise=noise), actions=fixed_actions(steps=1))
    b = record(PoseAlign6DEnv(depth_noise=noise), actions=fixed_actions(steps=1))
    clean = record(PoseAlign6DEnv(), actions=fixed_actions(steps=1))
    assert digest(a) == digest(b) != digest(clean)


def test_rendering_never_changes_the_simulation(reference_digest, gl_available):
    env = PoseAlign6DEnv(render_mode="rgb_array", render_size=(96, 128))
    transcript = record(env, render=True)
    frame = env.render()
    assert frame.shape == (96, 128, 3) and frame.dtype == np.uint8 and frame.std() > 0
    assert digest(transcript) == reference_digest


@pytest.mark.slow
@pytest.mark.parametrize("goal", ["6d", "planar"])
def test_a_snapshot_restored_in_a_fresh_process_continues_the_episode_bit_for_bit(goal):
    """``snapshot()`` mid-episode, ``restore`` in another interpreter's env: the next steps (and the
    next episode, through the env's own generator) give every byte the original env gives; the
    snapshot holds what the last step left in mjData (positions, contacts, constraint forces),
    not only the integration state."""
    import pickle

    kwargs = dict(goal=goal, num_points=64, camera_resolution=64)
    actions = fixed_actions(64, 16)
    env = PoseAlign6DEnv(**kwargs)
    env.reset(seed=SEED)
    for action in actions[:3]:
        env.step(action)
    snapshot = pickle.dumps(env.snapshot())
    data = env.task.physics.raw_data
    derived = {k: getattr(data, k).copy() for k in ("xpos", "qacc", "efc_force", "qacc_warmstart")}

    def continuation(env) -> list:
        out = []
        for action in actions[3:]:
            if env._needs_reset:
                out.append(env.reset())
            else:
                out.append(env.step(action))
        return out

    expected = digest(continuation(env))
    restored = PoseAlign6DEnv(**kwargs)
    restored.restore(pickle.loads(snapshot))
    again = restored.task.physics.raw_data
    assert all(np.array_equal(getattr(again, k), v) for k, v in derived.items())
    assert digest(continuation(restored)) == expected
    code = (
        "import pickle, sys; sys.path.insert(0, %r)\n"
        "from test_determinism import PoseAlign6DEnv, digest, fixed_actions\n"
        "env = PoseAlign6DEnv(**%r); env.restore(pickle.loads(sys.stdin.buffer.read()))\n"
        "out = []\n"
        "for a in fixed_actions(64, 16)[3:]:\n"
        "    out.append(env.reset() if env._needs_reset else env.step(a))\n"
        "print(digest(out))\n"
    ) % (str(Path(__file__).parent), kwargs)
    child = subprocess.run([sys.executable, "-c", code], input=snapshot, capture_output=True, check=True)
    assert child.stdout.decode().strip().splitlines()[-1] == expected
