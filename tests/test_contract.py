"""The environment's contract for agents: reset options, normals in the observation,
vector environments at episode boundaries (both autoreset modes), diverged simulations that
never look like data, the success threshold, lenient-but-strict motion, poke videos, and one
source of truth for the options."""

from __future__ import annotations

import dataclasses
import functools
import re
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from conftest import CorruptAtStep

import nonprehensile_gym
from nonprehensile_gym import suite
from nonprehensile_gym.config import TaskConfig
from nonprehensile_gym.env import PoseAlign6DEnv
from nonprehensile_gym.geometry import rotation_angle
from nonprehensile_gym.policies import planar_push_policy

SMALL = dict(num_points=64, camera_resolution=48)
"""Observation settings that keep these tests fast (the contract does not depend on them)."""

MOTION = np.array([0.6, -0.3, 0.0], np.float32)


def _action(location: int = 5, motion=MOTION) -> dict:
    return {"location": location, "motion": motion}


def _same_obs(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


# ---------------------------------------------------------------------- reset options
def test_reset_options_choose_object_scale_goal_and_initial_pose():
    env = PoseAlign6DEnv(split="all", **SMALL)
    obs, info = env.reset(seed=3, options={"object": "mug_01", "scale": 0.9})
    assert info["object"] == "mug_01" and info["scale"] == 0.9

    goal = np.array([0.45, 0.05, 0.12, 1.0, 0.0, 0.0, 0.0])
    obs, info = env.reset(seed=3, options={"object": "can_00", "goal": goal})
    assert np.array_equal(info["goal_pose"], goal)  # used exactly as given
    assert np.array_equal(env.task.episode.goal_position, goal[:3])

    start = np.array([0.55, -0.08, 0.2, 0.0, 1.0, 0.0, 0.0])  # upside down, 13 cm up
    obs, info = env.reset(seed=4, options={"object": "rubiks_cube_00", "scale": 1.0, "initial_pose": start})
    pose = info["object_pose"]
    assert np.linalg.norm(pose[:2] - start[:2]) < 0.02  # dropped straight down and settled
    assert pose[2] < 0.065 + 0.06  # on the floor, not where it was placed
    assert rotation_angle(pose[3:], start[3:]) < np.deg2rad(10)

    obs, info = env.reset(seed=5, options={"object": "bottle_00", "goal": "planar"})
    assert rotation_angle(info["goal_pose"][3:], info["object_pose"][3:]) < 1e-6  # planar: same orientation


def test_reset_options_replace_only_what_they_name():
    """The draws an option replaces are still made: naming the object the seed would have
    chosen anyway gives the very same episode."""
    env = PoseAlign6DEnv(**SMALL)
    obs, info = env.reset(seed=11)
    obs2, info2 = PoseAlign6DEnv(**SMALL).reset(seed=11, options={"object": info["object"], "scale": info["scale"]})
    assert _same_obs(obs, obs2) and np.array_equal(info["goal_pose"], info2["goal_pose"])


@pytest.mark.parametrize(
    "options, message",
    [
        ({"objekt": "mug_00"}, r"unknown key.*objekt.*valid.*initial_pose"),
        ({"object": "lunch_bag_00"}, r"options\['object'\].*valid"),  # not a train object
        ({"scale": 3.0}, r"options\['scale'\].*\[0.5, 1.5\]"),
        ({"scale": "big"}, r"options\['scale'\]"),
        ({"goal": "7d"}, r"options\['goal'\].*planar"),
        ({"goal": np.zeros(6)}, r"options\['goal'\].*\(7,\)"),
        ({"goal": [0.5, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0]}, r"options\['goal'\]"),  # zero quaternion
        ({"initial_pose": [2.0, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0]}, r"options\['initial_pose'\].*outside the bin"),
        ({"initial_pose": [0.5, 0.0, np.nan, 1.0, 0.0, 0.0, 0.0]}, r"options\['initial_pose'\]"),
        ("mug_00", r"options: must be a dict"),
    ],
)
def test_bad_reset_options_raise_naming_them(options, message):
    env = PoseAlign6DEnv(**SMALL)
    with pytest.raises(ValueError, match=message):
        env.reset(seed=0, options=options)


# ---------------------------------------------------------------------- normals and the pusher
def test_normals_are_an_optional_observation_key():
    plain = PoseAlign6DEnv(object_set="cube", **SMALL)
    assert "normals" not in plain.reset(seed=0)[0] and "normals" not in plain.observation_space.spaces
    env = PoseAlign6DEnv(object_set="cube", include_normals=True, **SMALL)
    obs, _ = env.reset(seed=0)
    n = env.num_points
    assert env.observation_space.contains(obs) and obs["normals"].shape == (2 * n, 3)
    assert np.allclose(np.linalg.norm(obs["normals"][:n], axis=1), 1.0, atol=1e-5)
    assert (obs["normals"][n:] == 0).all()
    # the same normals the poke uses
    assert np.allclose(obs["normals"][:n], env.task.episode.object_normals, atol=1e-6)
    # the rest of the observation is unchanged by the option
    obs_plain, _ = plain.reset(seed=0)
    assert all(np.array_equal(obs[k], obs_plain[k]) for k in obs_plain)


def test_the_scripted_pusher_reads_only_the_observation():
    with pytest.raises(ValueError, match="include_normals"):
        planar_push_policy(PoseAlign6DEnv(object_set="cube", **SMALL).reset(seed=0)[0])
    make = functools.partial(gym.make, "nonprehensile_gym:PoseAlignCubePlanar-v0", include_normals=True, **SMALL)
    envs = gym.vector.AsyncVectorEnv([make, make])
    try:
        obs, _ = envs.reset(seed=0)
        rng = np.random.default_rng(0)
        actions = [planar_push_policy({k: v[i] for k, v in obs.items()}, rng) for i in range(2)]
        batch = {"location": np.array([a["location"] for a in actions]),
                 "motion": np.stack([a["motion"] for a in actions])}  # fmt: skip
        _, rewards, *_ = envs.step(batch)
        assert np.isfinite(rewards).all()
    finally:
        envs.close()


# ---------------------------------------------------------------------- vector environments
def _make(steps: int, corrupt_at: int | None = None):
    env = gym.make("nonprehensile_gym:PoseAlignCubePlanar-v0", max_episode_steps=steps, **SMALL)
    return CorruptAtStep(env, corrupt_at) if corrupt_at else env


def _reference_episode(seed: int, steps: int, actions: list[dict], corrupt_at: int | None = None):
    """What one sub-environment must see: reset(seed), the actions, then reset() again."""
    env = _make(steps, corrupt_at)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions[:steps]:
        obs, reward, terminated, truncated, info = env.step(a)
        out.append((obs, reward, terminated, truncated, info))
        if terminated or truncated:
            break
    out.append(env.reset()[0])
    return out


def _step_after_reset(seed: int, steps: int, actions: list[dict]):
    """The first step of the second episode: reset(seed), ``steps`` actions, reset(), actions[steps]."""
    env = _make(steps)
    env.reset(seed=seed)
    for a in actions[:steps]:
        if any(env.step(a)[2:4]):
            break
    env.reset()
    return env.step(actions[steps])


def _batched(actions: list[dict], k: int) -> dict:
    return {"location": np.full(2, actions[k]["location"]), "motion": np.stack([actions[k]["motion"]] * 2)}


@pytest.mark.parametrize("mode", ["NEXT_STEP", "SAME_STEP"])
def test_async_vector_env_boundaries(mode):
    """Episodes of 2 steps on 2 workers: exactly what an agent sees at a boundary."""
    steps = 2
    actions = [_action(3, MOTION), _action(7, -MOTION), _action(1, MOTION / 2)]
    refs = [_reference_episode(100 + i, steps, actions) for i in range(2)]
    fns = [functools.partial(_make, steps) for _ in range(2)]
    envs = gym.vector.AsyncVectorEnv(fns, autoreset_mode=getattr(gym.vector.AutoresetMode, mode))
    try:
        obs, _ = envs.reset(seed=100)  # sub-environment i is seeded 100 + i
        for i in range(2):
            assert _same_obs({k: v[i] for k, v in obs.items()}, refs[i][0])
        for t in range(steps):
            obs, rewards, terminated, truncated, infos = envs.step(_batched(actions, t))
        for i, ref in enumerate(refs):
            if len(ref) != steps + 2 or ref[-2][2]:
                pytest.skip("an episode ended early (solved); the boundary test needs a full one")
            last_obs, last_reward, _, last_truncated, _ = ref[-2]
            assert truncated[i] and last_truncated and rewards[i] == last_reward
            got = {k: v[i] for k, v in obs.items()}
            if mode == "NEXT_STEP":
                assert _same_obs(got, last_obs)  # the true last observation
            else:
                assert _same_obs(got, ref[-1])  # already the next episode's first observation
                assert infos["_final_obs"][i] and _same_obs(infos["final_obs"][i], last_obs)
                assert infos["final_info"]["distance"][i] == ref[-2][4]["distance"]
        obs, rewards, terminated, truncated, infos = envs.step(_batched(actions, 2))
        for i, ref in enumerate(refs):
            got = {k: v[i] for k, v in obs.items()}
            if mode == "NEXT_STEP":
                # the reset step: the action was ignored; this transition must be skipped
                assert rewards[i] == 0.0 and not terminated[i] and not truncated[i]
                assert _same_obs(got, ref[-1])
            else:  # a real step of the new episode: the one a fresh env makes after reset()
                next_obs, next_reward, next_terminated, next_truncated, _ = _step_after_reset(100 + i, steps, actions)
                assert rewards[i] == next_reward != 0.0 and _same_obs(got, next_obs)
                assert (terminated[i], truncated[i]) == (next_terminated, next_truncated)
    finally:
        envs.close()


@pytest.mark.parametrize("mode", ["NEXT_STEP", "SAME_STEP"])
def test_a_diverged_simulation_in_a_vector_env_is_marked(mode):
    fns = [functools.partial(_make, 10, corrupt_at=2 if i == 0 else None) for i in range(2)]
    envs = gym.vector.AsyncVectorEnv(fns, autoreset_mode=getattr(gym.vector.AutoresetMode, mode))
    try:
        envs.reset(seed=0)
        envs.step(_batched([_action()], 0))
        obs, rewards, terminated, truncated, infos = envs.step(_batched([_action()], 0))
        info = infos if mode == "NEXT_STEP" else infos["final_info"]
        assert truncated[0] and not terminated[0]
        assert info["_physics_error"][0] and not info["_physics_error"][1]
        assert re.search("non-finite|BADQVEL|BADQACC", info["physics_error"][0])
        assert not truncated[1]
        assert np.isfinite(rewards).all()
    finally:
        envs.close()


# ---------------------------------------------------------------------- success distance, dm_env
def test_success_distance_is_an_option_of_both_adapters():
    loose = PoseAlign6DEnv(object_set="cube", goal="planar", success_distance=0.5, **SMALL)
    loose.reset(seed=0)  # every goal in the bin is within 0.5 m: the episode starts solved
    _, _, terminated, _, info = loose.step(_action())
    assert terminated and info["is_success"]
    strict = PoseAlign6DEnv(object_set="cube", goal="planar", success_distance=1e-5, **SMALL)
    strict.reset(seed=0)
    assert not strict.step(_action())[2]
    with pytest.raises(ValueError, match="success_distance"):
        PoseAlign6DEnv(success_distance=-0.01)

    env = suite.load("cube_planar", task_kwargs={"success_distance": 1e-5, **SMALL},
                     environment_kwargs={"time_limit": 2}, seed=0)  # fmt: skip
    env.reset()
    assert env.step(_action()).mid() and env.step(_action()).last()
    assert env.task.config.success_distance == 1e-5
    with pytest.raises(ValueError, match="time_limit"):
        suite.load("cube_planar", environment_kwargs={"time_limt": 2})


def test_suite_load_works_after_importing_the_package():
    code = ("import nonprehensile_gym, numpy as np\n"
            "env = nonprehensile_gym.suite.load('cube_planar', task_kwargs={'num_points': 32}, seed=0)\n"
            "print(env.reset().observation['points'].shape)")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    assert out.stdout.strip() == "(64, 3)"


def test_the_runtime_does_not_import_the_asset_tools():
    code = ("import sys, gymnasium as gym\n"
            "env = gym.make('nonprehensile_gym:PoseAlignCube6D-v0', num_points=32, camera_resolution=32)\n"
            "env.reset(seed=0)\n"
            "print(sorted(m for m in sys.modules if m.startswith('nonprehensile_gym.objects.')))")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    assert "stable_poses" not in out.stdout and "build" not in out.stdout, out.stdout


# ---------------------------------------------------------------------- actions
def test_motion_accepts_any_real_numeric_array_as_float32():
    reference = PoseAlign6DEnv(object_set="cube", **SMALL)
    reference.reset(seed=2)
    expected = reference.step(_action(4, np.array([1.0, 0.0, -1.0], np.float32)))[0]
    for motion in ([1, 0, -1], np.array([1, 0, -1], np.int64), np.array([1.0, 0.0, -1.0]), (1.0, 0.0, -1.0)):
        env = PoseAlign6DEnv(object_set="cube", **SMALL)
        env.reset(seed=2)
        assert _same_obs(env.step(_action(4, motion))[0], expected), motion
    # a float64 that float32 rounds is the float32 action
    a, b = PoseAlign6DEnv(object_set="cube", **SMALL), PoseAlign6DEnv(object_set="cube", **SMALL)
    a.reset(seed=2), b.reset(seed=2)
    third = np.array([1 / 3, -1 / 3, 0.1])
    assert _same_obs(a.step(_action(4, third))[0], b.step(_action(4, third.astype(np.float32)))[0])
    env = PoseAlign6DEnv(object_set="cube", **SMALL)
    env.reset(seed=2)
    for motion, message in [
        (np.array([True, False, True]), "real numeric"),
        (np.array([1j, 0, 0]), "real numeric"),
        (["a", "b", "c"], "real numeric"),
        ([0.5, 0.0], r"shape \(3,\)"),
        ([2, 0, 0], r"\[-1, 1\]"),
        ([np.inf, 0, 0], "finite"),
    ]:
        with pytest.raises(ValueError, match=f"motion.*{message}"):
            env.step(_action(0, motion))


# ---------------------------------------------------------------------- poke videos
@pytest.mark.slow
def test_poke_frames_show_the_poke_and_change_nothing(gl_available):
    kwargs = dict(object_set="cube", render_mode="rgb_array", render_size=(48, 64), **SMALL)
    recorded = PoseAlign6DEnv(render_poke_fps=20, **kwargs)
    plain = PoseAlign6DEnv(**kwargs)
    obs_r, _ = recorded.reset(seed=1)
    obs_p, _ = plain.reset(seed=1)
    for _ in range(2):
        obs_r, reward_r, *_, info_r = recorded.step(_action())
        obs_p, reward_p, *_, info_p = plain.step(_action())
        assert _same_obs(obs_r, obs_p) and reward_r == reward_p
    frames = info_r["poke_frames"]
    assert "poke_frames" not in info_p
    simulated = info_r["physics_steps"] * 0.002
    assert abs(len(frames) - simulated * 20) <= 1  # 20 frames per simulated second
    assert all(f.shape == (48, 64, 3) and f.dtype == np.uint8 for f in frames)
    parked = recorded.render()  # between steps the gripper is out of view
    assert max(np.abs(f.astype(int) - parked).sum() for f in frames) > 0
    with pytest.raises(ValueError, match="render_poke_fps"):
        PoseAlign6DEnv(render_poke_fps=10)  # needs rgb_array
    with pytest.raises(ValueError, match="render_poke_fps"):
        PoseAlign6DEnv(render_mode="rgb_array", render_poke_fps=0)


# ---------------------------------------------------------------------- one source of truth
def _arguments_table(doc: str) -> dict[str, str]:
    section = doc.split("## Arguments", 1)[1].split("##", 1)[0]
    rows = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 3 and cells[0] not in ("argument", "") and not set(cells[0]) <= {"-"}:
            rows[cells[0]] = cells[1]
    return rows


def _default_text(value) -> str:
    if dataclasses.is_dataclass(value):
        assert value == type(value)(), "a dataclass default must be its class's default instance"
        return f"{type(value).__name__}()"
    return repr(value).replace("'", '"')


def test_the_arguments_table_lists_exactly_the_task_config_and_the_adapters_options():
    table = _arguments_table(PoseAlign6DEnv.__doc__)
    adapter = {"config": "None", "render_mode": "None", "render_size": "(480, 640)", "render_poke_fps": "None"}
    assert list(table)[: len(TaskConfig.fields())] == list(TaskConfig.fields())
    assert set(table) == set(TaskConfig.fields()) | set(adapter)
    for f in dataclasses.fields(TaskConfig):
        assert table[f.name] == _default_text(f.default), f.name
    for name, default in adapter.items():
        assert table[name] == default, name


def test_the_env_and_the_task_share_one_config():
    config = TaskConfig(object_set="cube", num_points=32, camera_resolution=32, goal="planar")
    env = PoseAlign6DEnv(config=config, success_distance=0.02)
    assert env.task.config == dataclasses.replace(config, success_distance=0.02)
    assert env.config is env.task.config
    with pytest.raises(ValueError, match=r"unknown task option.*num_pionts.*valid"):
        PoseAlign6DEnv(num_pionts=3)
    assert nonprehensile_gym.TaskConfig is TaskConfig


# ---------------------------------------------------------------------- packaging
def test_save_video_names_the_video_extra_when_a_library_is_missing(tmp_path, monkeypatch):
    from nonprehensile_gym import rendering

    frames = [np.zeros((4, 4, 3), np.uint8)] * 2
    real_import = __import__

    def no_video_libraries(name, *args, **kwargs):
        if name.split(".")[0] in ("PIL", "imageio"):
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr("builtins.__import__", no_video_libraries)
    monkeypatch.setattr("importlib.import_module", lambda name: no_video_libraries(name))
    for suffix, package in ((".gif", "Pillow"), (".mp4", "imageio")):
        with pytest.raises(ImportError, match=rf"{package}.*nonprehensile-gym\[video\]"):
            rendering.save_video(frames, tmp_path / f"episode{suffix}")


@pytest.mark.slow
def test_the_sdist_carries_the_licence_and_the_readme_images(tmp_path):
    import tarfile
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    subprocess.run([sys.executable, "-m", "hatchling", "build", "-t", "sdist", "-d", str(tmp_path)], cwd=repo,
                   check=True, capture_output=True)  # fmt: skip
    (sdist,) = tmp_path.glob("*.tar.gz")
    with tarfile.open(sdist) as tar:
        names = {n.split("/", 1)[1] for n in tar.getnames() if "/" in n}
    readme = (repo / "README.md").read_text()
    images = set(re.findall(r"\]\((docs/[^)]+)\)", readme))
    assert images and images <= names, images - names
    assert "LICENSE" in names

