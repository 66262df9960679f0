"""A stochastic policy's randomness is its own: the evaluation's policy generator (and the Table 1
references', the scripted pusher's and the planner's) comes from the episode seed's policy branch,
never from the env's stream, so an exploration draw is independent of the episode's draws."""

from __future__ import annotations

from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
from scipy.stats import binomtest, fisher_exact

from benchmarks.pipeline.protocol import SPLITS, protocol_episodes
from benchmarks.pipeline.references import reference_episode
from nonprehensile_gym.objects import load_object_set
from nonprehensile_rl.evaluation import POLICY_STREAM, evaluate, policy_streams


class EndAfterFirstPoke(gym.Wrapper):
    """The episode ends at its first poke, without simulating it: the reset (object, scale, pose, goal)
    is the real env's, which is all that the draws under test depend on. Records each reset's scale."""

    def __init__(self, env):
        super().__init__(env)
        self.scales = []

    def reset(self, **kwargs):
        self.obs, self.info = self.env.reset(**kwargs)
        self.scales.append(self.info["scale"])
        return self.obs, self.info

    def step(self, action):
        return self.obs, 0.0, False, True, {**self.info, "is_success": False}


def test_hacmans_exploration_at_the_first_poke_is_ten_percent_on_every_scale():
    objects = load_object_set("procedural44")
    rows = protocol_episodes({s: objects.names(s) for s in SPLITS}, 60)["unseen_category"]
    env = EndAfterFirstPoke(gym.make("PoseAlign6D-v0", split="unseen_category", num_points=32, camera_resolution=32))
    explored = []

    def hacman_first_draw(points, flow, rng):  # agents/hacman.py act(): epsilon = rng.random(B) < 0.1
        explored.append(bool(rng.random(len(points))[0] < 0.1))
        return np.zeros(1, dtype=np.int64), np.zeros((1, 3), dtype=np.float32)

    args = SimpleNamespace(env_id="PoseAlign6D-v0", object_set=None)
    evaluate(hacman_first_draw, args, "cpu", {"unseen_category": env}, episodes={"unseen_category": rows},
             stochastic=True)  # fmt: skip
    assert len(explored) == len(env.scales) == 60
    # the exploration rate is 10 % within sampling error overall and on every scale against the others
    # (coupled to the env's stream, every exploration fell on the 0.8 scale: 4 of its 7, 0 of the 53 others)
    assert binomtest(sum(explored), len(explored), 0.1).pvalue > 0.01
    for scale in sorted(set(env.scales)):
        on = [e for e, s in zip(explored, env.scales) if s == scale]
        off = [e for e, s in zip(explored, env.scales) if s != scale]
        table = [[sum(on), len(on) - sum(on)], [sum(off), len(off) - sum(off)]]
        assert fisher_exact(table).pvalue > 0.01, (scale, table)


def test_the_policy_stream_is_a_branch_of_the_episode_seed_apart_from_the_envs():
    seed = 2968811710
    numpy_seq, torch_seq = policy_streams(seed)
    assert numpy_seq.entropy == seed and numpy_seq.spawn_key == (POLICY_STREAM, 0)
    assert torch_seq.spawn_key == (POLICY_STREAM, 1)
    env_draws = gym.utils.seeding.np_random(seed)[0].random(8)  # what reset(seed=seed) gives the env
    assert not np.isin(np.random.default_rng(numpy_seq).random(8), env_draws).any()
    # the same seed gives the same stream
    assert np.random.default_rng(policy_streams(seed)[0]).random() == np.random.default_rng(numpy_seq).random()
    for bad in (-1, 1.5, "3", True):
        with pytest.raises(ValueError, match="seed"):
            policy_streams(bad)


def test_the_references_draw_from_the_policy_branch(monkeypatch):
    import nonprehensile_gym.policies as policies

    seen = {}
    pusher = policies.planar_push_policy

    def recording_pusher(obs, rng=None, **kwargs):
        seen.setdefault("pusher", rng.bit_generator.state["state"]["state"])
        return pusher(obs, rng, **kwargs)

    class RecordingPlanner:
        def __init__(self, seed=0, **kwargs):
            seen["planner"] = np.random.default_rng(seed).bit_generator.state["state"]["state"]
            raise StopIteration  # the seed is all this test needs

    monkeypatch.setattr(policies, "planar_push_policy", recording_pusher)
    monkeypatch.setattr(policies, "OracleSearchPolicy", RecordingPlanner)
    seed = 3964924996
    job = ("scripted_pusher", "PoseAlign6D-v0", "procedural44", "train", "bottle_01", seed, 32, 32, {})
    reference_episode(job)
    with pytest.raises(StopIteration):
        reference_episode(("oracle_planner", *job[1:]))
    branch = np.random.default_rng(policy_streams(seed)[0]).bit_generator.state["state"]["state"]
    assert seen == {"pusher": branch, "planner": branch}
    assert branch != np.random.default_rng(seed).bit_generator.state["state"]["state"]


def test_the_scripted_evaluation_draws_from_each_episodes_policy_branch(monkeypatch):
    """nonprehensile_gym.policies.evaluate hands episode k's policy the numpy stream of
    policy_streams(seed + k), never a generator seeded like the env."""
    from nonprehensile_gym import policies

    seen = []

    def policy(obs, rng):
        seen.append(rng.bit_generator.state["state"]["state"])
        return {"location": 0, "motion": np.zeros(3, np.float32)}

    env = gym.make("PoseAlignCubePlanar-v0", max_episode_steps=1)
    policies.evaluate(env, policy, episodes=2, seed=7)
    expected = [np.random.default_rng(policy_streams(7 + k)[0]).bit_generator.state["state"]["state"]
                for k in range(2)]  # fmt: skip
    assert seen == expected
    assert seen[0] != np.random.default_rng(7).bit_generator.state["state"]["state"]
