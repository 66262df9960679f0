"""experiments/diversity.py and experiments/chain_noise.py: their measures on cases whose answer is
known, and end-to-end runs on untrained tiny actors of the max-entropy agents (the figures of
trained ones are in the committed ledgers, docs/results/)."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import build_actor, load_agent, small_args

from agents import diff_hysac, hysac
from experiments import chain_noise, diversity
from nonprehensile_gym.geometry import yaw_quaternion
from nonprehensile_rl.envs import env_kwargs


def test_mean_shift_counts_separated_blobs():
    rng = np.random.default_rng(0)
    one = rng.normal(0.0, 0.05, (200, 3))
    two = np.concatenate([one[:100] - 0.6, one[100:] + 0.6])
    three = np.concatenate([two, rng.normal(0.0, 0.05, (100, 3)) + [0.6, -0.6, 0.0]])
    assert diversity.mean_shift_modes(one, 0.25, 0.05) == 1
    assert diversity.mean_shift_modes(two, 0.25, 0.05) == 2
    assert diversity.mean_shift_modes(three, 0.25, 0.05) == 3
    # a blob below the share threshold is not a mode
    rare = np.concatenate([one, rng.normal(0.0, 0.05, (5, 3)) + 0.8])
    assert diversity.mean_shift_modes(rare, 0.25, 0.05) == 1


def test_pairwise_distance_by_hand():
    x = np.array([[0.0, 0.0], [3.0, 4.0], [0.0, 4.0]])
    assert diversity.mean_pairwise_distance(x) == pytest.approx((5 + 3 + 4) / 3)


def test_push_flip_rule():
    identity = np.array([1.0, 0.0, 0.0, 0.0])
    assert diversity.poke_kind(identity, yaw_quaternion(1.5)) == "push"  # turning about z keeps the face
    half = np.sqrt(0.5)
    assert diversity.poke_kind(identity, np.array([half, half, 0.0, 0.0])) == "flip"  # 90 deg about x
    small = np.array([np.cos(0.1), np.sin(0.1), 0.0, 0.0])  # 11 deg about x: a wobble
    assert diversity.poke_kind(identity, small) == "push"


def test_contact_octant_in_object_frame():
    pose = np.concatenate([[1.0, 2.0, 0.0], yaw_quaternion(np.pi / 2)])  # object x is world y
    assert diversity.contact_octant(np.array([1.0, 2.1, 0.05]), pose) == "+++"
    assert diversity.contact_octant(np.array([0.9, 2.0 - 1e-3, -0.01]), pose) == "-+-"


@pytest.mark.parametrize(
    ("draw", "entropy", "tolerance"),
    [
        # uniform on [-1, 1]^3, log 8: the estimator's known bias at a hard boundary (the samples near
        # a face have fewer neighbours) is +0.11 nats here, so the tolerance is wider than the Gaussian's
        (lambda rng: rng.uniform(-1, 1, (2000, 3)), 3 * np.log(2.0), 0.15),
        # N(0, 0.1^2 I): 1.5 log(2 pi e 0.01) = -2.65
        (lambda rng: 0.1 * rng.standard_normal((2000, 3)), 1.5 * np.log(2 * np.pi * np.e * 0.01), 0.1),
    ],
    ids=["uniform", "gaussian"],
)
def test_knn_entropy_recovers_known_entropies(draw, entropy, tolerance):
    x = draw(np.random.default_rng(0))
    assert abs(diversity.knn_entropy(x) - entropy) < tolerance


def test_knn_entropy_agrees_with_hysacs_exact_tanh_gaussian_entropy():
    """On a tanh-Gaussian, whose log-density HySAC computes exactly, -mean log pi and the
    density-free estimate agree: the two columns of the table measure the same thing there."""
    torch.manual_seed(0)
    mean, log_std = torch.tensor([0.3, -0.5, 0.0]), torch.tensor([-1.0, -1.5, -0.7])
    motion, log_prob = hysac.sample_motion(mean.expand(3000, 3), log_std.expand(3000, 3))
    own = float(-log_prob.mean())
    assert abs(diversity.knn_entropy(motion.numpy()) - own) < 0.1


def test_knn_entropy_needs_a_neighbour():
    with pytest.raises(ValueError, match="k: must be in 1..1"):
        diversity.knn_entropy(np.zeros((2, 3)), k=2)


def test_unknown_agent_is_named():
    with pytest.raises(ValueError, match="hacman"):
        diversity.load_agent("hacman")


def test_end_to_end_on_untrained_actors(tmp_path, capsys):
    models = []
    for name in diversity.AGENTS:
        agent = load_agent(name)
        args = small_args(agent)
        torch.manual_seed(0)
        actor = build_actor(agent, args)
        path = tmp_path / name / f"{name}.cleanrl_model"
        path.parent.mkdir()
        torch.save({"actor": actor.state_dict(), "args": vars(args)}, path)
        models.append(str(path))
    out = tmp_path / "diversity.json"
    args = ["--states", "2", "--samples", "16", "--rollouts", "2", "--json", str(out)]
    assert diversity.main(models + args) == 0
    results = json.loads(out.read_text())
    assert [r["agent"] for r in results.values()] == list(diversity.AGENTS)
    for r in results.values():
        s = r["states"]
        assert 0.0 < s["location_entropy_nats"] <= s["location_entropy_max_nats"] + 1e-6
        assert 1 <= s["distinct_points"] <= 16 and s["contact_pairwise_m"] > 0.0
        assert s["motion_modes_at_best"] >= 1 and s["motion_pairwise_at_best"] > 0.0
        assert np.isfinite(s["motion_entropy_own_at_best"]) and np.isfinite(s["motion_entropy_knn_at_best"])
        assert r["rollouts"]["rollouts"] == 2
    # the same seeds give the same figures
    assert diversity.main(models + args[:-1] + [str(tmp_path / "again.json")]) == 0
    assert json.loads((tmp_path / "again.json").read_text()) == results
    assert "push/flip seqs" in capsys.readouterr().out


def test_chain_noise_runs_on_untrained_chains(tmp_path, capsys):
    """experiments/chain_noise.py end to end on untrained tiny Diff-HySAC and Con-HySAC actors: every
    step's std within [min_std, 1], finite entropies; it refuses a Gaussian HySAC model by name."""
    models = {}
    for name in diversity.AGENTS:
        agent = load_agent(name)
        args = small_args(agent)
        torch.manual_seed(0)
        path = tmp_path / name / f"{name}.cleanrl_model"
        path.parent.mkdir()
        torch.save({"actor": build_actor(agent, args).state_dict(), "args": vars(args)}, path)
        models[name] = str(path)
    for name in ("diff_hysac", "con_hysac"):
        policy = diversity.load_policy(models[name])
        env = gym.make(policy[2].env_id, **env_kwargs(policy[2]))
        got = chain_noise.state_noise(policy, env, 0, 32)
        env.close()
        assert all(policy[2].min_std - 1e-6 <= s <= 1.0 + 1e-6 for s in got["step_std"])
        assert all(np.isfinite(got[k]) for k in ("h_last", "h_a0", "h_motion", "own_per_step"))
        if name == "diff_hysac":  # a lower bound (the kNN estimate has ~0.1 nat of its own error)
            assert got["dime_a0"] <= got["h_a0"] + 0.3
        assert 0.0 <= got["at_clip"] <= 1.0
        # a network whose output drives every last-step mean past the x0 clip reads 1.0 there
        out = policy[3].motion.out
        with torch.no_grad():
            out.weight.zero_()
            out.bias[:3] = -3.0 if name == "diff_hysac" else 20.0  # eps_theta / F_theta; the std part left
        env = gym.make(policy[2].env_id, **env_kwargs(policy[2]))
        assert chain_noise.state_noise(policy, env, 0, 8)["at_clip"] == 1.0
        env.close()
    assert chain_noise.main([models["diff_hysac"], models["con_hysac"], "--states", "1", "--samples", "16"]) == 0
    assert "H(a0) kNN" in capsys.readouterr().out
    with pytest.raises(ValueError, match="diff_hysac or con_hysac"):
        chain_noise.main([models["hysac"], "--states", "1", "--samples", "16"])


def test_dime_bound_is_exact_for_the_reversed_forward_process():
    """For a^0 ~ N(0, I) the DDPM forward process is stationary, so its exact reverse is
    a^(k-1) = sqrt(alpha_k) a^k + sqrt(beta_k) z: a chain with those steps has p(a^1:K | a^0) =
    q(a^1:K | a^0), the bound is tight, and the DIME estimate equals -log N(a^0; 0, I) chain by chain
    (its mean: the entropy of N(0, I_3), 3/2 log(2 pi e)). A chain with narrower steps reads lower."""
    K = 5
    alpha_bars = diff_hysac.vp_schedule(K)["alpha_bars"]
    alphas = alpha_bars / torch.cat([torch.ones(1), alpha_bars[:-1]])
    motion = type("Motion", (), {"alpha_bars": alpha_bars})

    def trace_with(shrink: float) -> dict:
        g = torch.Generator().manual_seed(0)
        trace = {"x": [torch.randn(4096, 3, generator=g)], "mean": [], "std": []}
        for k in range(K, 0, -1):
            mean = alphas[k - 1].sqrt() * trace["x"][-1]
            std = shrink * (1 - alphas[k - 1]).sqrt().expand_as(mean)
            trace["x"].append(mean + std * torch.randn(mean.shape, generator=g))
            trace["mean"].append(mean)
            trace["std"].append(std)
        return trace

    trace = trace_with(1.0)
    a0 = trace["x"][-1]
    minus_log_prior = (0.5 * a0**2 + 0.5 * np.log(2 * np.pi)).sum(-1)
    got = chain_noise.dime_bound(motion, trace)
    np.testing.assert_allclose(got.numpy(), minus_log_prior.numpy(), atol=1e-4)
    assert abs(float(got.mean()) - 1.5 * np.log(2 * np.pi * np.e)) < 0.1
    narrow = trace_with(0.5)
    assert float(chain_noise.dime_bound(motion, narrow).mean()) < diversity.knn_entropy(narrow["x"][-1].numpy())
