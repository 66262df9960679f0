"""The environment's promises: the Gymnasium contract, a sound poke, honest rewards,
goals at rest, errors that name the bad argument, divergence that is reported."""

from __future__ import annotations

import re
import subprocess
import sys

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from conftest import require_set
from gymnasium.utils.env_checker import check_env

import nonprehensile_gym  # noqa: F401  (registers the ids)
from nonprehensile_gym import suite
from nonprehensile_gym.env import PoseAlign6DEnv
from nonprehensile_gym.geometry import rotation_angle
from nonprehensile_gym.policies import evaluate, planar_push_policy


@pytest.mark.slow
def test_check_env_passes():
    env = PoseAlign6DEnv(objects=["can_00", "mug_00"])
    check_env(env, skip_render_check=True)


def test_observation_layout():
    env = PoseAlign6DEnv(num_points=300, camera_resolution=(96, 128))
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert obs["points"].shape == obs["goal_flow"].shape == (600, 3)
    assert (obs["mask"][:300] == 1).all() and (obs["mask"][300:] == 0).all()
    assert (obs["goal_flow"][300:] == 0).all() and np.abs(obs["goal_flow"][:300]).max() > 0
    # object points lie on the object: within its bounding sphere around its centre
    task = env.unwrapped.task
    radius = np.linalg.norm(task.episode.surface_points, axis=1).max()
    centre = task.physics.object_position()
    assert np.linalg.norm(obs["points"][:300] - centre, axis=1).max() <= radius + 0.005
    normals = task.episode.object_normals
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)
    assert env.action_space["location"].n == 300


def _cube_env(**kwargs):
    return PoseAlign6DEnv(object_set="cube", goal="planar", scales=(1.0,), **kwargs)


def _face_point(env, obs, axis: int, sign: float) -> int:
    """The observed point at the middle of the cube face whose normal is sign * e_axis."""
    n = env.num_points
    points, normals = obs["points"][:n], env.task.episode.object_normals
    centre = env.task.physics.object_position()
    on_face = np.flatnonzero(sign * normals[:, axis] > 0.95)
    assert len(on_face) > 0, "the face is not visible"
    offset = np.delete(points[on_face] - centre, axis, axis=1)
    return int(on_face[np.argmin(np.linalg.norm(offset, axis=1))])


def test_a_push_along_x_at_the_minus_x_face_moves_the_cube_along_x():
    env = _cube_env()
    for seed in range(10):  # a seed whose -x face is visible
        obs, _ = env.reset(seed=seed)
        if (env.task.episode.object_normals[:, 0] < -0.95).any():
            break
    location = _face_point(env, obs, axis=0, sign=-1.0)
    before = env.task.physics.object_position()
    obs, reward, terminated, truncated, info = env.step({"location": location, "motion": np.array([1, 0, 0], np.float32)})
    moved = env.task.physics.object_position() - before
    assert info["poke_valid"] and "physics_error" not in info
    assert moved[0] > 0.04, moved  # commanded 9 cm; the finger starts at the surface
    assert abs(moved[1]) < 0.3 * moved[0] and abs(moved[2]) < 0.01, moved


def test_an_invalid_poke_runs_no_motion_and_leaves_the_object_still():
    env = _cube_env()
    obs, _ = env.reset(seed=0)
    before = env.task.physics.data.qpos.copy()
    # a contact normal pointing into the floor puts the pre-contact pose under the floor
    env.task.episode.object_normals[0] = (0.0, 0.0, -1.0)
    obs, reward, terminated, truncated, info = env.step({"location": 0, "motion": np.array([0.5, 0, 0], np.float32)})
    assert info["poke_valid"] is False and "collision" in info["poke_invalid_reason"]
    assert info["physics_steps"] == 0 and not truncated
    obj = slice(6, 13)
    assert np.array_equal(env.task.physics.data.qpos[obj], before[obj])
    # a normal with no direction (a voxel averaging both sides of a thin wall) is invalid too
    env.task.episode.object_normals[1] = 0.0
    obs, reward, terminated, truncated, info = env.step({"location": 1, "motion": np.array([0.5, 0, 0], np.float32)})
    assert info["poke_valid"] is False and "normal undefined" in info["poke_invalid_reason"] and not truncated
    assert np.array_equal(env.task.physics.data.qpos[obj], before[obj])


def test_the_reward_is_zero_and_success_true_at_the_goal():
    env = PoseAlign6DEnv(objects=["mug_00"])
    env.reset(seed=4)
    task = env.task
    task.physics.set_object_pose(task.episode.goal_position, task.episode.goal_quaternion)
    obs = task.get_observation(env.np_random)
    info = task.info()
    # (the pose round-trips through a quaternion normalisation: nanometres at most)
    assert info["distance"] == pytest.approx(0.0, abs=1e-9) and task.get_reward() == pytest.approx(0.0, abs=1e-9)
    assert info["is_success"]
    assert np.abs(obs["goal_flow"]).max() < 1e-6
    # and a pose 4 cm away is a failure with reward -0.04
    task.physics.set_object_pose(task.episode.goal_position + (0.04, 0, 0), task.episode.goal_quaternion)
    assert task.get_reward() == pytest.approx(-0.04) and not task.info()["is_success"]


@pytest.mark.slow
@pytest.mark.parametrize("goal", ["6d", "planar"])
def test_goals_are_at_rest(goal):
    """A goal pose, simulated alone for 1 s, moves less than 2 mm and 2 degrees."""
    env = PoseAlign6DEnv(split="all", goal=goal)
    for seed in range(12):
        env.reset(seed=seed)
        task = env.task
        model, data = task.physics.model.ptr, task.physics.data.ptr
        task.physics.set_object_pose(task.episode.goal_position, task.episode.goal_quaternion)
        mujoco.mj_step(model, data, nstep=500)
        moved = np.linalg.norm(task.physics.object_position() - task.episode.goal_position)
        turned = rotation_angle(task.physics.object_quaternion(), task.episode.goal_quaternion)
        assert moved < 2e-3 and turned < np.deg2rad(2.0), (task.episode.name, goal, moved, turned)


@pytest.mark.slow
@pytest.mark.parametrize("set_name", ["procedural44", "housekeep44"])
def test_random_steps_over_every_object_raise_nothing(set_name):
    """5 random steps on each of the 44 objects (220 steps): finite, in-space observations."""
    objects = require_set(set_name)
    rng = np.random.default_rng(0)
    steps = 0
    for name in objects.names():
        env = PoseAlign6DEnv(object_set=set_name, split="all", objects=[name])
        obs, info = env.reset(seed=int(rng.integers(1 << 30)))
        for _ in range(5):
            action = {"location": int(rng.integers(400)), "motion": rng.uniform(-1, 1, 3).astype(np.float32)}
            obs, reward, terminated, truncated, info = env.step(action)
            steps += 1
            assert env.observation_space.contains(obs), name
            assert all(np.isfinite(v).all() for v in obs.values()) and np.isfinite(reward), name
            assert "physics_error" not in info, (name, info.get("physics_error"))
            if terminated or truncated:
                obs, info = env.reset()


def test_malformed_actions_raise_value_errors_that_name_the_field():
    env = PoseAlign6DEnv(objects=["can_00"])
    env.reset(seed=0)
    good = np.zeros(3, np.float32)
    cases = [
        ({"location": 0}, "keys"),
        ({"location": 0, "motion": good, "extra": 1}, "keys"),
        ([0, good], "dict"),
        ({"location": 400, "motion": good}, r"location.*\[0, 400\)"),
        ({"location": -1, "motion": good}, "location"),
        ({"location": 1.5, "motion": good}, "location"),
        ({"location": True, "motion": good}, "location"),
        ({"location": 0, "motion": np.zeros(2, np.float32)}, r"motion.*shape \(3,\)"),
        ({"location": 0, "motion": np.zeros(3, bool)}, "motion.*real numeric"),
        ({"location": 0, "motion": np.array([np.nan, 0, 0], np.float32)}, "motion.*finite"),
        ({"location": 0, "motion": np.array([1.5, 0, 0], np.float32)}, r"motion.*\[-1, 1\]"),
    ]
    for action, message in cases:
        with pytest.raises(ValueError, match=message):
            env.step(action)
    # numpy scalars and 0-d arrays are valid locations
    env.step({"location": np.int64(3), "motion": good})
    env.step({"location": np.array(5), "motion": good.astype(np.float64)})


def test_bad_arguments_list_the_valid_values():
    for kwargs, message in [
        ({"split": "test"}, "unseen_category"),
        ({"goal": "7d"}, "planar"),
        ({"objects": ["lunch_bag_00"]}, "valid"),  # not in the train split
        ({"object_set": "nope"}, "procedural44"),
        ({"num_points": 0}, "num_points"),
        ({"camera_resolution": 4}, "camera_resolution"),
        ({"density": -1.0}, "density"),
        ({"depth_noise": {"dropout": 1.5}}, "dropout"),
        ({"render_mode": "human"}, "rgb_array"),
        ({"friction_scale_range": (2.0, 1.0)}, "friction_scale_range"),
        ({"scales": []}, "scales"),
        ({"scales": [1.0, -0.5]}, "scales"),
        ({"poke_params": {"push_distance": 0.1}}, "poke_params: must be a PokeParams"),
        ({"config": {"goal": "planar"}}, "config: must be a TaskConfig"),
        ({"include_normals": "yes"}, "include_normals"),
        ({"objects": "can_00"}, "objects: must be a list"),
        ({"depth_noise": 0.003}, "depth_noise: must be None, a DepthNoise or a dict"),
        ({"success_distance": 0.0}, "success_distance"),
        ({"render_poke_fps": 30}, "render_poke_fps: needs render_mode='rgb_array'"),
        ({"render_mode": "rgb_array", "render_poke_fps": 1e6}, r"render_poke_fps: must be in \(0, "),
        ({"no_such_option": 1}, "valid"),
    ]:
        with pytest.raises(ValueError, match=message):
            PoseAlign6DEnv(**kwargs)
    for time_limit in (0, 2.5, True):
        with pytest.raises(ValueError, match="time_limit: must be an integer >= 1"):
            suite.load("cube_planar", environment_kwargs={"time_limit": time_limit})


def test_a_diverged_simulation_ends_the_episode_and_says_so():
    env = PoseAlign6DEnv(objects=["can_00"])
    obs, _ = env.reset(seed=0)
    env.task.physics.data.qvel[6] = np.nan  # corrupt the object's state
    obs, reward, terminated, truncated, info = env.step({"location": 0, "motion": np.zeros(3, np.float32)})
    assert truncated and not terminated and not info["is_success"]
    # MuJoCo notices the NaN itself (and resets its data): either report must come through
    assert re.search("non-finite|BADQVEL|BADQACC", info["physics_error"]), info["physics_error"]
    assert env.observation_space.contains(obs) and np.isfinite(reward)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"location": 0, "motion": np.zeros(3, np.float32)})
    env.reset(seed=1)  # and the environment recovers fully


def test_registered_ids_and_make_without_importing_the_package():
    for env_id in nonprehensile_gym.ENV_IDS:
        assert gym.spec(env_id).max_episode_steps == 10
    env = gym.make("PoseAlignCube6D-v0")
    obs, info = env.reset(seed=0)
    assert info["object"] == "cube"
    code = "import gymnasium as gym; e = gym.make('nonprehensile_gym:PoseAlign6D-v0'); print(e.spec.id)"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    assert out.stdout.strip().endswith("PoseAlign6D-v0")


def test_time_limit_truncates_after_ten_steps():
    env = gym.make("PoseAlign6D-v0", objects=["rubiks_cube_00"])
    env.reset(seed=0)
    for t in range(10):
        _, _, terminated, truncated, _ = env.step({"location": 0, "motion": np.zeros(3, np.float32)})
        if terminated:
            pytest.skip("solved by a null action (cannot happen for a 6D goal)")
    assert truncated and t == 9


def test_dm_env_suite_gives_the_same_episode_as_gymnasium():
    env = suite.load("pose_align_6d", seed=5)
    timestep = env.reset()
    assert timestep.first()
    gym_env = PoseAlign6DEnv()
    obs, _ = gym_env.reset(seed=5)
    for key in obs:
        assert np.array_equal(obs[key], timestep.observation[key])
    action = {"location": 10, "motion": np.array([0.3, -0.2, 0.0], np.float32)}
    timestep = env.step(action)
    obs, reward, *_ = gym_env.step(action)
    assert timestep.reward == reward and np.array_equal(timestep.observation["points"], obs["points"])
    assert set(env.action_spec()) == {"location", "motion"} and env.action_spec()["location"].num_values == 400
    with pytest.raises(ValueError, match="pose_align_6d"):
        suite.load("nope")


@pytest.mark.slow
def test_the_scripted_pusher_solves_most_cube_planar_episodes():
    """The task is solvable and the primitive sound: a heuristic pusher succeeds."""
    result = evaluate(gym.make("PoseAlignCubePlanar-v0", include_normals=True), planar_push_policy, episodes=10,
                      seed=100)  # fmt: skip
    assert result["success_rate"] >= 0.6, result


def test_save_video_writes_a_gif(tmp_path, gl_available):
    from nonprehensile_gym.rendering import save_video

    env = PoseAlign6DEnv(objects=["mug_00"], render_mode="rgb_array", render_size=(64, 80))
    env.reset(seed=0)
    frames = [env.render()]
    env.step({"location": 0, "motion": np.array([0.5, 0.0, 0.0], np.float32)})
    frames.append(env.render())
    path = save_video(frames, tmp_path / "episode.gif")
    assert path.stat().st_size > 100
    with pytest.raises(ValueError, match="suffix"):
        save_video(frames, tmp_path / "episode.avi")
