"""The replay buffer of nonprehensile_rl: what it stores of an observation, the environment
contract's boundary rule, its ring, and its saved state."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import AGENT_TEST_POINTS, CorruptAtStep

from nonprehensile_gym.arena import BIN_CENTER
from nonprehensile_rl.buffer import ReplayBuffer, store_transitions

N = AGENT_TEST_POINTS


def test_buffer_keeps_xyz_and_flow_within_a_quarter_millimetre():
    """Anywhere in the crop (its 8 corners included: up to 0.5 m above the bin's centre) within 0.25 mm;
    within 0.25 m of the bin's centre (where the object is) within 2^-13 m = 0.12 mm, which needs the
    centre subtracted before float16 (absolute x = 0.5 m would round by up to 0.24 mm)."""
    from nonprehensile_gym.observation import CROP_HIGH, CROP_LOW

    rb = ReplayBuffer(10, N, 1, "cpu")
    rng = np.random.default_rng(0)
    points = BIN_CENTER + rng.uniform(-0.27, 0.27, (2 * N, 3)) * [1, 1, 0.9] + [0, 0, 0.2]
    corners = np.array([[(CROP_LOW, CROP_HIGH)[(c >> k) & 1][k] for k in range(3)] for c in range(8)])
    points[N : N + 8] = corners  # background rows
    points = points.astype(np.float32)
    flow = np.concatenate([rng.uniform(-0.5, 0.5, (N, 3)), np.zeros((N, 3))]).astype(np.float32)
    i = rb.add_obs(points, flow)
    p, f = rb.observations(np.array([i]))
    error = np.abs(p[0].numpy() - points)
    assert error.max() <= 2.5e-4
    near = np.abs(points - BIN_CENTER).max(1) < 0.25
    assert near.sum() > N // 4 and error[near].max() <= 2.0**-13 + 1e-7  # (+ float32 rounding)
    assert np.abs(f[0].numpy() - flow).max() <= 2.5e-4


# ----------------------------------------------------------------------------------- the boundary rule
@pytest.fixture(scope="module")
def vector_steps():
    """30 steps of a real vector env (2 workers, NEXT_STEP autoreset, worker 0 diverging at every
    episode's 4th step): the initial observation and, per step, the actions and what step returned."""

    def thunk(diverge):
        def make():
            env = gym.make("PoseAlignCubePlanar-v0", num_points=N, camera_resolution=64)
            return CorruptAtStep(env, 4) if diverge else env  # a real divergence: the env reports it

        return make

    envs = gym.vector.AsyncVectorEnv(
        [thunk(True), thunk(False)], autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP
    )
    obs, _ = envs.reset(seed=3)
    rng, steps = np.random.default_rng(0), []
    for _ in range(30):
        location, motion = rng.integers(0, N, 2), rng.uniform(-1, 1, (2, 3)).astype(np.float32)
        steps.append((location, motion, *envs.step({"location": location, "motion": motion})))
    envs.close()
    return obs, steps



@pytest.mark.slow
def test_buffer_never_stores_a_boundary_or_physics_error_transition(vector_steps):
    """Every agent's store_transitions on the same real vector-env steps stores exactly the
    within-episode transitions, in order, each with its own observation and next observation
    (within the float16 rounding of the buffer): built here independently of the agent's code."""
    obs, steps = vector_steps
    rb = ReplayBuffer(1000, N, 2, "cpu")
    obs_ids = np.array([rb.add_obs(obs["points"][i], obs["goal_flow"][i]) for i in range(2)])
    current = [(obs["points"][i], obs["goal_flow"][i]) for i in range(2)]  # each worker's observation
    prev_done, expected = np.zeros(2, bool), []
    saw_reset_step = saw_error = truncated_stored = 0
    for location, motion, next_obs, rewards, terminations, truncations, infos in steps:
        for i in range(2):
            nxt = (next_obs["points"][i], next_obs["goal_flow"][i])
            if prev_done[i]:
                assert rewards[i] == 0.0  # the NEXT_STEP reset step: nothing to learn from
                saw_reset_step += 1
            elif "physics_error" in infos and infos["_physics_error"][i]:
                assert i == 0 and truncations[i]  # the env reports the divergence and ends the episode
                saw_error += 1
            else:
                expected.append((current[i], nxt, location[i], motion[i], rewards[i], terminations[i]))
                truncated_stored += int(truncations[i])
            current[i] = nxt
        store_transitions(rb, obs_ids, prev_done, next_obs, location, motion, rewards, terminations, infos)
        prev_done = terminations | truncations
    assert saw_reset_step >= 2 and saw_error >= 2 and truncated_stored >= 1
    assert len(rb) == len(expected) == rb.end
    follows = {id(t[0][0]): k for k, t in enumerate(expected)}  # an observation -> its transition
    links = 0
    for k, ((o, f), (o2, f2), loc, mot, rew, term) in enumerate(expected):
        assert (rb.location[k], rb.reward[k], rb.terminated[k]) == (loc, np.float32(rew), float(term))
        np.testing.assert_array_equal(rb.motion[k], mot)
        for ids, (want_points, want_flow) in ((rb.obs_id, (o, f)), (rb.next_obs_id, (o2, f2))):
            points, flow = rb.observations(ids[k : k + 1])
            np.testing.assert_allclose(points[0].numpy(), want_points, rtol=0, atol=2.5e-4)
            np.testing.assert_allclose(flow[0].numpy(), want_flow, rtol=0, atol=2.5e-4)
        if id(o2) in follows:  # the same worker's next transition starts from this one's next observation
            assert rb.obs_id[follows[id(o2)]] == rb.next_obs_id[k]  # linked by id: stored once
            links += 1
    assert links >= 20
    # a success is stored as terminated (no bootstrap), a 10-step truncation as not terminated (bootstrap)
    assert np.all(rb.reward[: rb.end] > -1.0) and np.all(rb.reward[: rb.end] < 0.0)



def test_buffer_ring_wraps_without_serving_an_overwritten_observation():
    """A buffer of 8 transitions (13 observation slots) through 300 vector steps of 2 workers with
    episodes of 1-4 steps: after every step each transition it holds serves its own observation and
    next observation (never a slot overwritten since), it keeps most of the last 8, and its saved
    state samples what it did."""
    rb = ReplayBuffer(8, N, 2, "cpu")
    rng = np.random.default_rng(0)
    count = 0

    def observation():  # a fresh observation, numbered exactly in the flow (k / 256 is exact in float16)
        nonlocal count
        count += 1
        points = (BIN_CENTER + rng.uniform(-0.2, 0.2, (2 * N, 3))).astype(np.float32)
        flow = np.zeros((2 * N, 3), np.float32)
        flow[:N] = count / 256
        return points, flow

    def number(ids):  # the observation numbers the buffer serves for these ids
        return (rb.observations(ids)[1][:, 0, 0] * 256).round().long().tolist()

    first = [observation() for _ in range(2)]
    obs_ids = np.array([rb.add_obs(*o) for o in first])
    current, prev_done = [count - 1, count], np.zeros(2, bool)
    lengths, ages, expected = rng.integers(1, 5, 2), np.zeros(2, int), []
    for _ in range(300):
        nxt = [observation() for _ in range(2)]
        numbers = [count - 1, count]
        next_obs = {"points": np.stack([o[0] for o in nxt]), "goal_flow": np.stack([o[1] for o in nxt])}
        terminations, truncations = np.zeros(2, bool), np.zeros(2, bool)
        for i in range(2):
            if not prev_done[i]:
                ages[i] += 1
                terminations[i] = ages[i] == lengths[i] and rng.random() < 0.5
                truncations[i] = ages[i] == lengths[i] and not terminations[i]
                expected.append((current[i], numbers[i]))
            else:
                ages[i], lengths[i] = 0, rng.integers(1, 5)
            current[i] = numbers[i]
        store_transitions(
            rb, obs_ids, prev_done, next_obs, rng.integers(0, N, 2), rng.uniform(-1, 1, (2, 3)),
            np.full(2, -0.1, np.float32), terminations, {},
        )  # fmt: skip
        prev_done = terminations | truncations
        held = np.arange(rb.start, rb.end) % rb.size
        served = list(zip(number(rb.obs_id[held]), number(rb.next_obs_id[held]), strict=True))
        assert served == expected[rb.start : rb.end]
    assert rb.obs_written > 10 * rb.obs_slots and rb.end == len(expected) > 10 * rb.size
    assert len(rb) >= rb.size // 2  # observations are dropped with their transitions, not much more
    restored = ReplayBuffer(8, N, 2, "cpu")
    restored.load_state_dict(rb.state_dict())
    a, b = rb.sample(16, np.random.default_rng(1)), restored.sample(16, np.random.default_rng(1))
    for key in ("location", "motion", "reward", "terminated"):
        assert torch.equal(a[key], b[key])
    for key in ("obs", "next_obs"):
        assert all(torch.equal(x, y) for x, y in zip(a[key], b[key], strict=True))



def test_resume_refuses_a_buffer_of_another_size():
    """The stored transitions index observation rings of the saved sizes: other sizes would mix up
    next observations silently."""
    rb = ReplayBuffer(100, N, 1, "cpu")
    rb.add_obs(np.zeros((2 * N, 3), np.float32), np.zeros((2 * N, 3), np.float32))
    ReplayBuffer(100, N, 1, "cpu").load_state_dict(rb.state_dict())
    with pytest.raises(ValueError, match="--buffer-size"):
        ReplayBuffer(50, N, 1, "cpu").load_state_dict(rb.state_dict())
    with pytest.raises(ValueError, match="--num-envs"):  # more envs: more observation slots
        ReplayBuffer(100, N, 2, "cpu").load_state_dict(rb.state_dict())
