"""The diffusion and consistency agents' promises: agents/diff_hysac.py (Diff-HySAC),
agents/con_hysac.py (Con-HySAC), agents/hybrid_diff_td3.py and agents/hybrid_con_td3.py.

Every test runs on CPU; the end-to-end ones with the tiny network, 64 + 64 points and 64 x 64
cameras on the cube task. The math tests check each known pitfall of diffusion and consistency
policies in max-entropy RL (docs/reference.md) on the policy modules.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.distributions as D
from conftest import (
    AGENT_TEST_POINTS,
    assert_same_seed_same_losses,
    load_agent,
    small_args,
    train_resume_reload,
)

import nonprehensile_gym  # noqa: F401
from nonprehensile_rl.blocks import Mish
from nonprehensile_rl.cli import parse_args

diff_hysac, con_hysac = load_agent("diff_hysac"), load_agent("con_hysac")
diff_td3, con_td3 = load_agent("hybrid_diff_td3"), load_agent("hybrid_con_td3")
hysac = load_agent("hysac")
NAMES = ["diff_hysac", "con_hysac", "hybrid_diff_td3", "hybrid_con_td3"]
N = AGENT_TEST_POINTS  # the test setting of conftest.small_args
F_DIM = 64  # the tiny backbone's feature width: the policy-module tests use the agents' own modules


def diffusion(K=5, learn_std=True, seed=0):
    """The motion chain of Diff-HySAC's own Actor (tiny preset); learn_std=False: the fixed-std ablation."""
    torch.manual_seed(seed)
    if learn_std:
        return diff_hysac.Actor("tiny", N, K).motion
    return diff_hysac.DiffusionMotion(F_DIM, diff_hysac.DIFFUSION_WIDTHS["tiny"], K, diff_hysac.Args.min_std,
                                      learn_std=False)  # fmt: skip


def consistency(steps=2, seed=0):
    """The consistency sampler of Con-HySAC's own Actor (tiny preset)."""
    torch.manual_seed(seed)
    return con_hysac.Actor("tiny", N, steps).motion


def gaussian_part(chain_log_prob, motion):
    """The chain log-likelihood without its tanh correction: the sum of the steps' Gaussian terms."""
    return chain_log_prob + torch.log(1 - motion**2 + 1e-6).sum(-1)


def steps_log_density(trace):
    """sum_k log N(a^(k-1); mu_k, sigma_k^2) at the reparameterised sample a^(k-1) = mu_k + sigma_k z_k,
    i.e. sum_k -z_k^2 / 2 - log sigma_k - log(2 pi) / 2, from a chain's recorded z and std."""
    return sum(
        (-0.5 * z**2 - std.log() - 0.5 * math.log(2 * math.pi)).sum(-1)
        for z, std in zip(trace["z"], trace["std"])
    )


def explicit_log_density(trace):
    """sum_k log N(a^(k-1); mu_k, sigma_k^2) from the chain's sampled a^(k-1) and its predicted mean and
    std, a function of the weights through all three (so autograd sees every path)."""
    return sum(
        (-0.5 * ((x - mean) / std) ** 2 - std.log() - 0.5 * math.log(2 * math.pi)).sum(-1)
        for x, mean, std in zip(trace["x"][1:], trace["mean"], trace["std"])
    )


# ----------------------------------------------------------------------------------- the VP schedule
@pytest.mark.parametrize("agent", [diff_hysac, diff_td3], ids=["diff_hysac", "hybrid_diff_td3"])
@pytest.mark.parametrize("K", [2, 5, 10])
def test_vp_schedule_turns_the_action_into_noise_for_any_k(agent, K):
    """alpha_bar_K < 0.01: a^K ~ N(0, I) is the right start (the linear DDPM 1e-4..2e-2 schedule
    would leave alpha_bar_5 = 0.95); alpha_bar_K = exp(-(b_min + b_max) / 2) whatever K."""
    s = agent.vp_schedule(K)
    assert s["alpha_bars"][-1] < 0.01
    assert math.isclose(s["alpha_bars"][-1].item(), math.exp(-5.05), rel_tol=1e-4)
    assert torch.all(s["alpha_bars"][1:] < s["alpha_bars"][:-1])  # monotone: every step denoises
    # the posterior coefficients: the last step (k = 1) returns the predicted clean action itself
    assert math.isclose(s["coef_x0"][0].item(), 1.0, rel_tol=1e-5) and abs(s["coef_xk"][0].item()) < 1e-6
    assert s["posterior_var"][0].item() < 1e-7  # zero posterior variance at k = 1: hence the floor


def ddpm_reference(schedule: dict, x: torch.Tensor, eps: torch.Tensor, k: int):
    """From a^k = x and eps_theta at step k: DDPM's predicted clean action (Eq. 15, unclipped) and its
    posterior mean written as Eq. 11, 1/sqrt(alpha_k) (a^k - beta_k / sqrt(1 - alpha_bar_k) eps)."""
    alpha_bars = schedule["alpha_bars"]
    alphas = alpha_bars / torch.cat([torch.ones(1), alpha_bars[:-1]])
    i = k - 1
    x0 = (x - (1 - alpha_bars[i]).sqrt() * eps) / alpha_bars[i].sqrt()
    return x0, (x - (1 - alphas[i]) / (1 - alpha_bars[i]).sqrt() * eps) / alphas[i].sqrt()


def test_chain_step_mean_is_ddpms_posterior_mean():
    """mu_k = coef_x0 a0_hat + coef_xk a^k (DDPM Eq. 7 with Eq. 15) equals DDPM's Eq. 11,
    1/sqrt(alpha_k) (a^k - beta_k / sqrt(1 - alpha_bar_k) eps), wherever a0_hat is not clipped."""
    m = diffusion(K=5)
    s = diff_hysac.vp_schedule(5)
    cond = m.cond(torch.randn(256, F_DIM))
    checked = 0
    for k in range(1, 6):
        x = torch.randn(256, 3) * 0.3
        eps, _ = m.network(x, k, cond)
        mean, _ = m.step_distribution(x, k, cond)
        x0, eq11 = ddpm_reference(s, x, eps, k)
        unclipped = x0.abs() < diff_hysac.X0_CLIP
        torch.testing.assert_close(mean[unclipped], eq11[unclipped], rtol=1e-4, atol=1e-5)
        checked += int(unclipped.sum())
    assert checked > 500


def test_td3_chain_step_is_ddpms_posterior_mean():
    """HybridDiff-TD3's deterministic step is DDPM's posterior mean (Eq. 11 where a0_hat is not
    clipped), and at k = 1 the predicted clean action itself, unclipped (coef_x0_1 = 1, coef_xk_1 = 0)."""
    torch.manual_seed(0)
    m = diff_td3.Actor("tiny", N).motion
    s = diff_td3.vp_schedule(5)
    cond = m.cond(torch.randn(256, F_DIM))
    checked = 0
    with torch.no_grad():
        for k in range(1, 6):
            x = torch.randn(256, 3) * (3.0 if k == 1 else 0.3)  # at k = 1 past the clip too
            emb = m.time_mlp(torch.full((1,), float(k)))
            eps = m.out(m.mid(cond + m.inp_x(x) + m.inp_t(emb)))  # the noise predictor, spelled out
            x0, eq11 = ddpm_reference(s, x, eps, k)
            step = m.step(x, k, cond)
            if k == 1:
                torch.testing.assert_close(step, x0, rtol=1e-5, atol=1e-5)
                assert x0.abs().max() > diff_td3.X0_CLIP  # so the missing clip was exercised
                continue
            unclipped = x0.abs() < diff_td3.X0_CLIP
            torch.testing.assert_close(step[unclipped], eq11[unclipped], rtol=1e-4, atol=1e-5)
            checked += int(unclipped.sum())
    assert checked > 500


def test_td3_consistency_sampler_renoises_with_sqrt_tau2_minus_sigma_min2():
    """HybridCon-TD3's two steps: f(80 z, 80), then f(clip(a, +-X0_CLIP) + sqrt(tau^2 - sigma_min^2) z', tau)."""
    torch.manual_seed(0)
    m = con_td3.Actor("tiny", N, 2).motion
    calls, original = [], m.consistency_map

    def recorded(x, sigma, cond):
        out = original(x, sigma, cond)
        calls.append((x, sigma, out))
        return out

    m.consistency_map = recorded
    with torch.no_grad():
        m.chain(torch.randn(20000, F_DIM))
    (x1, s1, a1), (x2, s2, _) = calls
    tau = con_td3.karras_sigmas(2)[1]
    assert s1 == pytest.approx(80.0) and s2 == tau and x1.std().item() == pytest.approx(80.0, rel=0.02)
    noise = x2 - a1.clamp(-con_td3.X0_CLIP, con_td3.X0_CLIP)
    assert noise.std().item() == pytest.approx(math.sqrt(tau**2 - 0.002**2), rel=0.02)
    assert abs(noise.mean().item()) < 5 * tau / math.sqrt(noise.numel())  # 5 standard errors


@pytest.mark.parametrize("kind", ["diffusion", "consistency"])
def test_the_learned_std_depends_on_the_state(kind):
    """The per-step std is state-conditioned (the point's feature enters its network), not one
    learned scalar: at the same step input and level, two features give two stds."""
    m = diffusion(K=5) if kind == "diffusion" else consistency(steps=2)
    level = 3 if kind == "diffusion" else m.sigmas[-1]
    x = torch.randn(256, 3).clamp(-2, 2)
    with torch.no_grad():
        _, std_a = m.step_distribution(x, level, m.cond(torch.randn(256, F_DIM)))
        _, std_b = m.step_distribution(x, level, m.cond(torch.randn(256, F_DIM)))
        _, std_c = m.step_distribution(x, level, m.cond(torch.zeros(256, F_DIM)))
    assert (std_a - std_b).abs().mean() > 1e-3 and (std_a - std_c).abs().mean() > 1e-3


# ----------------------------------------------------------------------------------- the chain log-likelihood
@pytest.mark.parametrize("kind", ["diffusion", "consistency"])
def test_chain_log_prob_is_the_sum_of_the_steps_gaussians_plus_the_tanh_correction(kind):
    """log pi(path) = sum_k log N(a^(k-1); mu_k, sigma_k^2) - log|d tanh(a^0) / d a^0|, each term
    computed here by torch.distributions from the recorded path, each step's distribution recomputed
    from the step's recorded input at the step's own level (k = K..1, or the consistency sigmas)."""
    m = diffusion(K=5) if kind == "diffusion" else consistency(steps=2)
    feature = torch.randn(7, 5, F_DIM)
    torch.manual_seed(1)
    motion, log_prob, trace = m.chain(feature, trace=True)
    steps = 5 if kind == "diffusion" else 2
    assert len(trace["mean"]) == steps and motion.shape == (7, 5, 3) and log_prob.shape == (7, 5)
    # the path: step j's distribution is the model's at step j's input and level, and (diffusion)
    # its sample is the next step's input
    levels = range(5, 0, -1) if kind == "diffusion" else m.sigmas
    inputs = trace["x"][:-1] if kind == "diffusion" else trace["x"]
    with torch.no_grad():
        for j, (x, level) in enumerate(zip(inputs, levels, strict=True)):
            mean, std = m.step_distribution(x, level, m.cond(feature))
            torch.testing.assert_close(trace["mean"][j], mean, rtol=0, atol=0)
            torch.testing.assert_close(trace["std"][j], std, rtol=0, atol=0)
            if kind == "diffusion":
                torch.testing.assert_close(trace["x"][j + 1], mean + std * trace["z"][j], rtol=0, atol=0)
    if kind == "consistency":  # the first input is pure noise at sigma_max, the second a re-noised sample
        assert trace["x"][0].std() > 10 * trace["x"][1].std() > 0
    # each step's sample: the next step's input (diffusion) or the step's output (consistency)
    outputs = (
        trace["x"][1:]
        if kind == "diffusion"
        else [m + s * z for m, s, z in zip(trace["mean"], trace["std"], trace["z"])]
    )
    expected = sum(
        D.Normal(mean, std).log_prob(out).sum(-1)
        for mean, std, out in zip(trace["mean"], trace["std"], outputs)
    )
    pre_tanh = outputs[-1]
    torch.testing.assert_close(motion, torch.tanh(pre_tanh))
    expected = expected - D.TanhTransform().log_abs_det_jacobian(pre_tanh, torch.tanh(pre_tanh)).sum(-1)
    # CleanRL's log(1 - tanh^2 + 1e-6) differs from the exact Jacobian by the 1e-6 only
    torch.testing.assert_close(log_prob, expected, rtol=1e-4, atol=5e-4)
    # the Jacobian term matters: it is not negligible beside the Gaussian sum
    assert (log_prob - gaussian_part(log_prob, motion)).abs().max() > 1e-2
    # the agents' estimator is the per-step average (the target entropy -|A| keeps its meaning)
    module = diff_hysac if kind == "diffusion" else con_hysac
    torch.manual_seed(1)
    _, per_step = module.sample_motion(m, feature)
    torch.testing.assert_close(per_step, log_prob / steps)


@pytest.mark.parametrize("kind", ["diffusion", "consistency"])
def test_the_final_action_is_squashed_never_clamped(kind):
    """With the network driving the last mean past the x0 clip (+3, tanh 0.995), the mean stays
    where the network puts it (a clamp would hold it at +3, with no gradient past it), the final
    pre-tanh sample is kept as drawn (tanh bounds the motion) and its log-density is the
    Gaussian's at that unclamped point, with the tanh Jacobian."""
    m = diffusion(K=5) if kind == "diffusion" else consistency(steps=2)
    with torch.no_grad():  # diffusion: eps_theta = -3, x0_hat in 3.4-5.6; consistency: F_theta = 8, mean 3.7-4.4
        m.out.weight[:3] = 0.0
        m.out.bias[:3] = -3.0 if kind == "diffusion" else 8.0
    torch.manual_seed(3)
    motion, log_prob, trace = m.chain(torch.randn(4000, F_DIM), trace=True)
    mean, std, z = trace["mean"][-1], trace["std"][-1], trace["z"][-1]
    pre = mean + std * z
    assert mean.min() > 3.2 and mean.max() < 6.0  # beyond the clip, short of float32 tanh saturation
    assert (pre > 3.0).float().mean() > 0.9 and (motion > math.tanh(3.0)).float().mean() > 0.9
    torch.testing.assert_close(motion, torch.tanh(pre))
    earlier = sum(D.Normal(mu, sd).log_prob(x).sum(-1) for mu, sd, x in
                  zip(trace["mean"][:-1], trace["std"][:-1], trace["x"][1:] if kind == "diffusion" else
                      [a + b * c for a, b, c in zip(trace["mean"], trace["std"], trace["z"])][:-1]))  # fmt: skip
    last = D.Normal(mean, std).log_prob(pre).sum(-1) - torch.log(1 - torch.tanh(pre) ** 2 + 1e-6).sum(-1)
    torch.testing.assert_close(log_prob, earlier + last, rtol=1e-4, atol=5e-4)


def test_one_step_consistency_log_prob_is_a_tanh_gaussians_given_its_starting_noise():
    """With one step, Con-HySAC's motion GIVEN the starting noise x = 80 z0 is a tanh-Gaussian around
    f_theta(80 z0, 80): its log-prob equals HySAC's tanh_gaussian_log_prob (the same Jacobian
    convention). The policy itself is a mixture of such Gaussians over z0 (next test), not one."""
    m = consistency(steps=1)
    torch.manual_seed(2)
    _, log_prob, trace = m.chain(torch.randn(4, 9, F_DIM), trace=True)
    (mean,), (std,), (z,) = trace["mean"], trace["std"], trace["z"]
    torch.testing.assert_close(log_prob, hysac.tanh_gaussian_log_prob(mean + std * z, mean, std.log()))


@pytest.mark.parametrize("kind", ["diffusion", "consistency"])
def test_chain_log_prob_has_a_gradient_because_the_std_is_learned(kind):
    """The learned std makes the entropy term move the policy: its Gaussian part has a gradient.
    With a FIXED per-step std (the DDPM posterior std, floored) and reparameterised sampling each
    step's log N(a^(k-1); mu, sigma^2) = -z^2/2 - log sigma - const at the sample, whatever the
    weights: the entropy gives the chain no gradient at all (only the tanh Jacobian remains, which
    merely pulls a^0 towards 0), and an auto-tuned temperature would drift. Hence the learned std."""
    m = diffusion(K=5) if kind == "diffusion" else consistency(steps=2)
    feature = torch.randn(6, 8, F_DIM)
    motion, log_prob, trace = m.chain(feature, trace=True)
    params = list(m.parameters())
    grads = torch.autograd.grad(log_prob.sum(), params, allow_unused=True, retain_graph=True)
    assert sum(float(g.abs().sum()) for g in grads if g is not None) > 1e-3
    grads = torch.autograd.grad(steps_log_density(trace).sum(), params, allow_unused=True, retain_graph=True)
    assert sum(float(g.abs().sum()) for g in grads if g is not None) > 1e-3  # through the learned std
    if kind == "diffusion":
        # each step's log N(a^(k-1); mu_k, sigma_k^2) written as a function of the weights (through the
        # sampled a^(k-1) and the predicted mean): the learned-std chain's has a gradient ...
        grads = torch.autograd.grad(explicit_log_density(trace).sum(), params, allow_unused=True)
        assert sum(float(g.abs().sum()) for g in grads if g is not None) > 1e-3
        # ... the fixed-std chain's is connected to the weights but its gradient vanishes
        fixed = diffusion(K=5, learn_std=False)
        motion, _, trace = fixed.chain(feature, trace=True)
        density = explicit_log_density(trace)
        assert density.requires_grad
        grads = torch.autograd.grad(density.sum(), list(fixed.parameters()), allow_unused=True, retain_graph=True)
        assert max(float(g.abs().max()) for g in grads if g is not None) < 1e-5
        # ... while the same chain's motion does depend on the weights (the Q term has its gradient)
        grads = torch.autograd.grad(motion.sum(), list(fixed.parameters()), allow_unused=True)
        assert sum(float(g.abs().sum()) for g in grads if g is not None) > 1e-3


@pytest.mark.parametrize("kind", ["diffusion", "fixed", "consistency"])
def test_every_std_that_enters_a_log_prob_is_floored(kind):
    """The last DDPM step has zero posterior variance: without a floor its log-density diverges.
    Driven to its extremes (raw log-std -1e4 and +1e4) every std stays in [min_std, 1]."""
    m = consistency(steps=2) if kind == "consistency" else diffusion(K=5, learn_std=kind == "diffusion")
    feature = torch.randn(5, 6, F_DIM)
    for raw in (-1e4, 1e4, None):
        if raw is not None:
            with torch.no_grad():
                m.out.weight[3:] = 0.0
                m.out.bias[3:] = raw
        _, log_prob, trace = m.chain(feature, trace=True)
        stds = torch.stack(trace["std"])
        floor = m.min_std
        assert floor == (con_hysac.Args.min_std if kind == "consistency" else diff_hysac.Args.min_std) > 0
        assert stds.min() >= floor * (1 - 1e-6) and stds.max() <= 1.0 + 1e-6
        assert torch.isfinite(log_prob).all()
        if raw == -1e4:
            torch.testing.assert_close(stds.min(), torch.tensor(floor))


def test_noise_free_chain_is_deterministic_and_sampled_chain_is_not():
    for m in (diffusion(), consistency()):
        feature = torch.randn(3, 4, F_DIM)
        a1, a2 = m.chain(feature, deterministic=True)[0], m.chain(feature, deterministic=True)[0]
        assert torch.equal(a1, a2)
        assert not torch.equal(m.chain(feature)[0], m.chain(feature)[0])


# ----------------------------------------------------------------------------------- the consistency map
@pytest.mark.parametrize("agent", [con_hysac, con_td3], ids=["con_hysac", "hybrid_con_td3"])
def test_consistency_map_is_the_identity_at_sigma_min(agent):
    """f(x, sigma_min) = x exactly (c_skip = 1, c_out = 0: the boundary condition of a consistency
    model), whatever the weights; at sigma_max the output is almost all network (c_skip ~ 4e-5)."""
    torch.manual_seed(0)
    m = agent.Actor("tiny", N, 2).motion
    x = torch.randn(10, 3) * 2
    cond = m.cond(torch.randn(10, F_DIM))
    out = m.consistency_map(x, agent.SIGMA_MIN, cond)
    f = out[0] if isinstance(out, tuple) else out
    torch.testing.assert_close(f, x, rtol=0, atol=1e-7)
    c_skip, c_out, c_in = agent.consistency_coefficients(agent.SIGMA_MAX)
    assert c_skip < 1e-4 and math.isclose(c_out, 0.5 * (80 - 0.002) / math.hypot(80, 0.5))
    assert math.isclose(c_in, 1 / math.hypot(80, 0.5))
    # Karras' rho = 7 levels: one step starts at sigma_max; two steps re-noise at 2.5
    assert agent.karras_sigmas(1) == [80.0]
    s2 = agent.karras_sigmas(2)
    assert s2[0] == pytest.approx(80.0) and 2.4 < s2[1] < 2.6


def test_two_step_consistency_sampler_renoises_with_sqrt_tau2_minus_sigma_min2():
    """The second step's input is the first output plus N(0, tau^2 - sigma_min^2) noise."""
    m = consistency(steps=2)
    feature = torch.randn(20000, F_DIM)
    with torch.no_grad():
        _, _, trace = m.chain(feature, trace=True)
    first = trace["mean"][0] + trace["std"][0] * trace["z"][0]
    tau = con_hysac.karras_sigmas(2)[1]
    noise = trace["x"][1] - first
    assert noise.std().item() == pytest.approx(math.sqrt(tau**2 - 0.002**2), rel=0.02)
    assert trace["x"][0].std().item() == pytest.approx(80.0, rel=0.02)  # x = sigma_max z at the start


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_the_actor_gradient_is_clipped_to_actor_grad_clip(name, tmp_path, monkeypatch):
    """Inside train(): every actor update clips the gradient norm of the actor's parameters to
    --actor-grad-clip (default 1.0, Diffusion-QL: 1-2 for a chain; pinned in test_agents.py). A short
    run's norms are ~0.02-0.04, so the clip is set to 0.01 here to see it act."""
    agent = load_agent(name)
    monkeypatch.chdir(tmp_path)
    calls, original = [], torch.nn.utils.clip_grad_norm_

    def recorded(parameters, max_norm, *args, **kwargs):
        parameters = list(parameters)
        norm = original(parameters, max_norm, *args, **kwargs)
        after = torch.linalg.vector_norm(torch.stack([q.grad.norm() for q in parameters if q.grad is not None]))
        calls.append((max_norm, len(parameters), float(norm), float(after)))
        return norm

    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", recorded)
    args = small_args(agent, total_timesteps=90, learning_starts=60, utd=0.25, policy_frequency=1, actor_grad_clip=0.01)
    agent.train(args)
    n_actor = len(list(agent.Actor("tiny", N).parameters()))
    assert len(calls) >= 5 and all(c[0] == 0.01 and c[1] == n_actor for c in calls)
    assert sum(c[2] > 0.01 for c in calls) >= 3  # the clip acted ...
    assert all(c[3] <= 0.01 * (1 + 1e-4) for c in calls)  # ... and every update's gradient is within it


# ----------------------------------------------------------------------------------- the actor losses
@pytest.mark.parametrize("name", NAMES)
def test_a_function_of_the_motion_reaches_every_step_of_the_chain(name):
    """Gradients flow through the whole chain: a function of the final motion (a stand-in for -Q)
    reaches every step's network input (the step embedding, one per step) and the backbone."""
    agent = load_agent(name)
    torch.manual_seed(0)
    actor = agent.Actor("tiny", N)
    embeddings = []

    def keep(module, inputs, output):
        output.retain_grad()
        embeddings.append(output)

    actor.motion.time_mlp.register_forward_hook(keep)
    points = torch.rand(2, 2 * N, 3) * 0.3 + torch.tensor([0.35, -0.15, 0.06])
    flow = torch.zeros_like(points)
    flow[:, :N] = 0.05
    if name.endswith("hysac"):
        _, feature = actor(points, flow)
        motion, _ = agent.sample_motion(actor.motion, feature)
    else:
        motion = actor(points, flow)
    assert motion.shape == (2, N, 3) and motion.abs().max() <= 1.0
    (-motion[..., 0].sum()).backward()  # a stand-in for -Q: any function of the final motion
    m = actor.motion
    for p in (
        m.cond.weight,
        m.inp_x.weight,
        m.inp_t.weight,
        m.time_mlp[1].weight,
        actor.backbone.seg[0].weight,
    ):
        assert p.grad is not None and p.grad.abs().sum() > 0
    steps = m.K if "diff" in name else m.steps
    assert len(embeddings) == steps and all(e.grad.abs().sum() > 0 for e in embeddings)


@pytest.mark.parametrize("name", ["hybrid_diff_td3", "hybrid_con_td3"])
def test_td3_chain_never_locks_its_action_at_the_x0_clip(name):
    """A TD3 chain's last output is the pre-tanh action itself (HybridDiff-TD3: a0_hat, as
    coef_xk_1 = 0; HybridCon-TD3: the last consistency map), so a clip there would be a clamp of
    the action: past it the deterministic policy gradient is exactly zero and the motion stays at
    tanh(X0_CLIP) for good (HybridDiff-TD3's first seed-1 run: 55 % of the motion axes stuck there).
    With a network that drives that output far past the clip, the motion goes beyond tanh(X0_CLIP)
    and a function of it still has a gradient; for every sampler length."""
    agent = load_agent(name)
    for steps in (1, 2) if name == "hybrid_con_td3" else (5,):
        torch.manual_seed(0)
        m = agent.Actor("tiny", N, steps).motion
        with torch.no_grad():
            m.out.weight.zero_()
            # HybridDiff-TD3: eps_theta = -5 everywhere, a0_hat lies past X0_CLIP at k = 1 even after
            # the per-step chain noise of the earlier steps (min tanh 0.9993);
            # HybridCon-TD3: F_theta = 10, c_out(tau) F_theta ~ 5 > X0_CLIP at both noise levels used
            # (80 and 2.5; c_out ~ 0.49-0.5), yet short of float32 tanh saturation
            m.out.bias.fill_(-5.0 if name == "hybrid_diff_td3" else 10.0)
        feature = torch.randn(64, F_DIM)
        for deterministic in (True, False):
            m.zero_grad()
            torch.manual_seed(1)
            motion = m.chain(feature, deterministic)
            assert motion.min() > float(np.tanh(agent.X0_CLIP)) + 1e-4, steps  # not held at tanh(X0_CLIP)
            motion.sum().backward()
            assert m.out.bias.grad.abs().min() > 0, steps


def test_diff_hysac_objective_is_hysacs_with_the_chain_estimator():
    """The closed-form critic target and actor loss are HySAC's, term by term, once log pi_m is the
    chain's per-step log-likelihood (paper section 2.2): checked on random inputs."""
    torch.manual_seed(0)
    logits, q, lp = torch.randn(3, 6), -torch.rand(3, 6), torch.randn(3, 6)
    r, d = -torch.rand(3), torch.tensor([0.0, 1.0, 0.0])
    for agent in (diff_hysac, con_hysac):
        torch.testing.assert_close(
            agent.soft_target(r, d, logits, q, lp, 0.1, 0.2, 0.99),
            hysac.soft_target(r, d, logits, q, lp, 0.1, 0.2, 0.99),
        )
        torch.testing.assert_close(
            agent.hysac_actor_loss(logits, q, lp, 0.1, 0.2)[0],
            hysac.hysac_actor_loss(logits, q, lp, 0.1, 0.2)[0],
        )


# ----------------------------------------------------------------------------------- end to end
@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_trains_saves_resumes_reloads_and_evaluates(name, tmp_path, monkeypatch):
    """A run with a checkpoint at step 100; a second run resumed from that checkpoint continues
    with exactly the losses the uninterrupted run had; the saved model reloads and evaluates."""
    agent = load_agent(name)
    monkeypatch.chdir(tmp_path)
    full, results = train_resume_reload(agent, name, tmp_path, checkpoint_every=100)
    run_dir = Path(full["run_dir"])
    actor_records = [r for r in full["losses"] if "actor_loss" in r]
    assert actor_records and all(math.isfinite(r["actor_loss"]) for r in actor_records)
    assert all(r["actor_grad_norm"] > 0 for r in actor_records)  # the chain's gradient, clipped
    if name.endswith("hysac"):
        assert all(math.isfinite(r["motion_entropy"]) for r in actor_records)
        assert actor_records[-1]["alpha_m"] != actor_records[0]["alpha_m"]  # auto-tuned
    # the evaluation is deterministic (most probable location, noise-free chain): the same episodes
    again = agent.train(small_args(agent, load_model=str(run_dir / f"{name}.cleanrl_model"), eval_only=True))
    assert again["eval"][0][1]["train"]["distance"] == results["train"]["distance"]


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_same_seed_gives_identical_first_losses(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert_same_seed_same_losses(load_agent(name))


@pytest.mark.parametrize("name", NAMES)
def test_args_follow_part_one_and_the_cpu_preset(name):
    """The same Args as the part-1 sibling (plus the policy's own), the paper defaults, the CPU preset."""
    agent = load_agent(name)
    sibling = hysac if name.endswith("hysac") else load_agent("hacman")
    fields = {f.name for f in dataclasses.fields(agent.Args)}
    sibling_fields = {f.name for f in dataclasses.fields(sibling.Args)}
    steps = "diffusion_steps" if "diff" in name else "consistency_steps"
    assert sibling_fields <= fields and {steps, "actor_grad_clip"} <= fields
    paper = parse_args(agent.Args, [])
    assert (
        paper.policy_lr,
        paper.batch_size,
        paper.utd,
        paper.learning_starts,
        paper.num_points,
        paper.env_id,
    ) == (
        1e-4,
        64,
        2.0,
        10_000,
        400,
        "PoseAlign6D-v0",
    )
    assert getattr(paper, steps) == (5 if "diff" in name else 2)
    cpu = parse_args(agent.Args, ["--preset", "cpu", f"--{steps.replace('_', '-')}", "1"])
    assert cpu.net == "tiny" and cpu.num_points == 200 and getattr(cpu, steps) == 1


@pytest.mark.parametrize("agent", [diff_hysac, con_hysac, diff_td3, con_td3],
                         ids=["diff_hysac", "con_hysac", "hybrid_diff_td3", "hybrid_con_td3"])  # fmt: skip
def test_paper_noise_predictor_is_diffusion_qls(agent):
    """The noise predictor as Diffusion-QL's, a sinusoidal step embedding 16 -> 32 -> 16,
    then 3 x 256 Mish (the paper preset), on [a^k, emb(k), the point's 128-d feature]."""
    motion = agent.Actor("paper", N).motion
    emb = [m for m in motion.time_mlp if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in emb] == [(16, 32), (32, 16)]
    assert motion.time_mlp[0].dim == 16 and isinstance(motion.time_mlp[2], Mish)  # nn.Mish's function
    assert (motion.cond.in_features, motion.inp_x.in_features, motion.inp_t.in_features) == (128, 3, 16)
    hidden = [motion.cond.out_features] + [m.out_features for m in motion.mid if isinstance(m, torch.nn.Linear)]
    assert hidden == [256, 256, 256]
    assert sum(isinstance(m, Mish) for m in motion.mid) == 3
    assert motion.out.in_features == 256


def test_one_step_consistency_policy_is_a_mixture_not_one_gaussian():
    """The mean of the one-step sampler's Gaussian depends on its starting noise z0: for one state,
    the means spread, so the motion policy is a mixture of tanh-Gaussians (its log-density is not
    the path's)."""
    m = consistency(steps=1)
    with torch.no_grad():
        m.out.weight.mul_(20.0)  # an output that depends visibly on its input
        torch.manual_seed(3)
        _, _, trace = m.chain(torch.randn(1, F_DIM).expand(512, F_DIM), trace=True)
    assert trace["mean"][0].std(0).min() > 10 * trace["std"][0].mean() / 512**0.5


@pytest.mark.parametrize("kind", ["diffusion", "consistency"])
def test_the_last_mean_has_a_gradient_beyond_the_old_clip(kind):
    """No dead zone: the last step's mean is not clamped, so a mean beyond +-X0_CLIP (where a clamp
    held it with zero gradient, in Q's and the Jacobian's terms alike) still moves with the weights;
    earlier steps keep the clip."""
    m = diffusion(K=5) if kind == "diffusion" else consistency(steps=2)
    clip = (diff_hysac if kind == "diffusion" else con_hysac).X0_CLIP
    with torch.no_grad():  # eps (or F) such that the mean lies just beyond the clip, where tanh still has a slope
        m.out.weight[:3] *= 0.01
        m.out.bias[:3] = -8.0 if kind == "diffusion" else 8.0
    cond = m.cond(torch.randn(64, F_DIM))
    x = torch.randn(64, 3) * 0.1
    if kind == "diffusion":
        last, earlier = m.step_distribution(x, 1, cond)[0], m.step_distribution(x, 3, cond)[0]
    else:
        last, earlier = (m.step_distribution(x, m.sigmas[-1], cond, last=flag)[0] for flag in (True, False))
    assert last.abs().min() > clip and last.abs().max() < clip + 2  # the case a clamp would have cut
    loss = torch.tanh(last).sum() - torch.log(1 - torch.tanh(last) ** 2 + 1e-6).sum()  # a Q-like and the Jacobian term
    (grad,) = torch.autograd.grad(loss, m.out.weight)
    assert grad[:3].abs().sum() > 0
    assert earlier.abs().max() <= clip  # intermediate steps stay bounded


@pytest.mark.parametrize("kind", ["diffusion", "consistency"])
def test_the_last_step_estimator_is_the_last_gaussian_with_the_jacobian(kind):
    """estimator "last_step": log N(a; mu_last, sigma_last^2) - sum log(1 - tanh(a)^2 + 1e-6) at the
    sampled motion, not divided by the number of steps; "path" keeps the paper's sum / steps; the
    same draws give the same motion either way."""
    agent = diff_hysac if kind == "diffusion" else con_hysac
    m = diffusion(K=5) if kind == "diffusion" else consistency(steps=2)
    feature = torch.randn(4, 9, F_DIM)
    torch.manual_seed(5)
    motion, last_step, trace = m.chain(feature, trace=True, estimator="last_step")
    torch.manual_seed(5)
    same_motion, path, _ = m.chain(feature, estimator="path")
    assert torch.equal(motion, same_motion)
    mean, std = trace["mean"][-1], trace["std"][-1]
    pre = mean + std * trace["z"][-1]
    expected = D.Normal(mean, std).log_prob(pre).sum(-1) - torch.log(1 - torch.tanh(pre) ** 2 + 1e-6).sum(-1)
    torch.testing.assert_close(last_step, expected, rtol=1e-4, atol=5e-4)
    steps = m.K if kind == "diffusion" else m.steps
    torch.manual_seed(5)
    _, per_step = agent.sample_motion(m, feature, "path")
    torch.manual_seed(5)
    _, unscaled = agent.sample_motion(m, feature, "last_step")
    torch.testing.assert_close(per_step, path / steps)
    torch.testing.assert_close(unscaled, last_step)
    with pytest.raises(ValueError, match="estimator"):
        m.chain(feature, estimator="dime")


def test_the_td3_chain_is_sampled_as_diffusion_ql_samples():
    """HybridDiff-TD3's chain adds the DDPM posterior's fixed std at every step but the last
    (Diffusion-QL's p_sample), reparameterised; the evaluation chain (a^K = 0) has no noise, and
    chain_noise=False leaves a^K the only randomness."""
    torch.manual_seed(0)
    noisy = diff_td3.Actor("tiny", N, 5).motion
    quiet = diff_td3.Actor("tiny", N, 5, chain_noise=False).motion
    quiet.load_state_dict(noisy.state_dict())
    feature = torch.randn(2048, F_DIM, requires_grad=True)
    torch.manual_seed(1)
    a = noisy.chain(feature)
    torch.manual_seed(1)
    b = quiet.chain(feature)  # the same a^K: the difference is the per-step noise
    assert not torch.equal(a, b) and (a - b).abs().mean() > 1e-3
    assert torch.equal(noisy.chain(feature, deterministic=True), quiet.chain(feature, deterministic=True))
    (grad,) = torch.autograd.grad(a.sum(), feature)  # Q's gradient passes through the noisy chain
    assert grad.abs().sum() > 0
    assert float(noisy.posterior_var[0]) == 0.0  # the last step: DDPM's posterior has no variance
