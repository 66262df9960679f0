"""The oracle search planner's promises: its search leaves no trace (the next step is the
same, bit for bit, as without it), it draws only from its own seeded generator, and it
solves an easy goal."""

from __future__ import annotations

import numpy as np
import pytest

from nonprehensile_gym.env import PoseAlign6DEnv
from nonprehensile_gym.geometry import final_tilt_deg, tilt_angle
from nonprehensile_gym.policies import OracleSearchPolicy

FAST = {"num_points": 128, "camera_resolution": 64}


def _same_step(a, b) -> None:
    """Two env.step outputs are identical to the bit."""
    obs_a, reward_a, term_a, trunc_a, info_a = a
    obs_b, reward_b, term_b, trunc_b, info_b = b
    for key in obs_a:
        assert obs_a[key].tobytes() == obs_b[key].tobytes(), key
    assert (reward_a, term_a, trunc_a) == (reward_b, term_b, trunc_b)
    assert info_a["distance"] == info_b["distance"]
    assert info_a["object_pose"].tobytes() == info_b["object_pose"].tobytes()
    assert info_a["physics_steps"] == info_b["physics_steps"]


@pytest.mark.slow
@pytest.mark.parametrize("objects, goal, seed", [(None, "6d", 3), (["mug_00"], "6d", 5)])
def test_search_restores_the_state_exactly(objects, goal, seed):
    """The env's next steps after a search equal the steps without it, bit for bit, and
    the search does not consume the env's generator."""
    scene = {"object_set": "cube"} if objects is None else {"split": "all", "objects": objects}
    kwargs = dict(FAST, goal=goal, **scene)
    searched, plain = PoseAlign6DEnv(**kwargs), PoseAlign6DEnv(**kwargs)
    searched.reset(seed=seed)
    plain.reset(seed=seed)
    # a beam exercises both levels: first pokes via task.poke, second pokes on a fresh cast
    policy = OracleSearchPolicy(k=6, beam=2, k2=3, seed=0)
    predictions = 0
    for _ in range(2):
        rng_before = searched.np_random.bit_generator.state
        plan = policy.search(searched)
        assert searched.np_random.bit_generator.state == rng_before
        assert plan.simulated_pokes >= 6
        step_searched = searched.step(plan.action)
        _same_step(step_searched, plain.step(plan.action))
        # determinism makes the planner's prediction exact
        if np.isfinite(plan.predicted_score):  # (not when every simulated poke was invalid)
            assert plan.predicted_distance == step_searched[4]["distance"]
            predictions += 1
        if step_searched[2] or step_searched[3]:
            break
    assert predictions >= 1  # the exactness was checked at least once


@pytest.mark.slow
def test_same_seed_same_plan():
    env = PoseAlign6DEnv(object_set="cube", goal="6d", **FAST)
    env.reset(seed=1)
    first = OracleSearchPolicy(k=8, seed=4).search(env)
    second = OracleSearchPolicy(k=8, seed=4).search(env)
    assert first.action["location"] == second.action["location"]
    assert first.action["motion"].tobytes() == second.action["motion"].tobytes()
    assert first.predicted_distance == second.predicted_distance


@pytest.mark.parametrize("seed", [0, 2])
def test_solves_an_easy_planar_cube_goal(seed):
    """A planar cube goal (push it to a new x, y) is solved within a few pokes."""
    env = PoseAlign6DEnv(object_set="cube", goal="planar", **FAST)
    obs, info = env.reset(seed=seed)
    start = info["distance"]
    policy = OracleSearchPolicy(k=16, seed=seed)
    for pokes in range(1, 6):
        obs, reward, terminated, truncated, info = env.step(policy(env, obs))
        if terminated or truncated:
            break
    assert info["is_success"], (start, info["distance"])
    assert "physics_error" not in info


def test_tilt_angle_ignores_yaw_and_sees_a_face_change():
    yaw = np.array([np.cos(0.6), 0.0, 0.0, np.sin(0.6)])  # 1.2 rad about world z
    on_side = np.array([np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0])  # 90 deg about x
    assert tilt_angle(np.array([1.0, 0, 0, 0]), yaw) == pytest.approx(0.0, abs=1e-12)
    assert tilt_angle(np.array([1.0, 0, 0, 0]), on_side) == pytest.approx(np.pi / 2)
    # the evaluations' final tilt: the same angle of two 7D poses, in degrees, whatever their positions
    pose = lambda quat: np.concatenate([np.random.default_rng(0).uniform(-0.1, 0.1, 3), quat])
    assert final_tilt_deg(pose(on_side), pose(yaw)) == pytest.approx(90.0)
    assert final_tilt_deg(pose(yaw), pose(np.array([1.0, 0, 0, 0]))) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("kwargs", [{"k": 0}, {"beam": -1}, {"k2": 0}, {"tilt_weight": -1.0},
                                    {"mix": {"fling": 1.0}}, {"mix": {"push": 0.0}}])  # fmt: skip
def test_bad_arguments_raise(kwargs):
    with pytest.raises(ValueError):
        OracleSearchPolicy(**kwargs)


def test_escalation_draws_more_only_while_nothing_improves(monkeypatch):
    """k_max: while no candidate improves on the current state another k are simulated, up
    to k_max; the state is still restored exactly; k_max = k searches once."""
    import nonprehensile_gym.policies as policies

    kwargs = dict(FAST, object_set="cube", goal="6d")
    searched, plain = PoseAlign6DEnv(**kwargs), PoseAlign6DEnv(**kwargs)
    searched.reset(seed=2)
    plain.reset(seed=2)
    assert OracleSearchPolicy(k=4, k_max=4, seed=0).search(searched).simulated_pokes <= 4
    monkeypatch.setattr(policies, "MIN_IMPROVEMENT", 1e3)  # nothing counts as an improvement
    plan = OracleSearchPolicy(k=4, k_max=12, gap_share=0.0, seed=0).search(searched)
    assert plan.simulated_pokes == 12 or plan.predicted_distance < searched.unwrapped.task.config.success_distance
    _same_step(searched.step(plan.action), plain.step(plan.action))
    monkeypatch.setattr(policies, "MIN_IMPROVEMENT", -1e3)  # everything improves: one batch
    assert OracleSearchPolicy(k=4, k_max=12, gap_share=0.0, seed=0).search(searched).simulated_pokes <= 4
    with pytest.raises(ValueError, match="k_max"):
        OracleSearchPolicy(k=8, k_max=4)
    with pytest.raises(ValueError, match="gap_share"):
        OracleSearchPolicy(gap_share=1.5)


def test_required_improvement_near_the_goal():
    """gap_share: far from the goal a 1 cm improvement suffices; near it, half the way to success."""
    policy = OracleSearchPolicy(gap_share=0.5)
    assert policy._required(0.20, 0.03) == pytest.approx(0.01)  # capped at MAX_REQUIRED
    assert policy._required(0.036, 0.03) == pytest.approx(0.003)  # half of the 6 mm still to go
    assert policy._required(0.0305, 0.03) == pytest.approx(1e-3)  # never below MIN_IMPROVEMENT
    assert OracleSearchPolicy(gap_share=0.0)._required(0.20, 0.03) == pytest.approx(1e-3)
