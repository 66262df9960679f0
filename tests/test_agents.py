"""The reference agents' promises: agents/hacman.py (HACMan's HybridTD3) and agents/hysac.py (HySAC).

The agent files are single-file scripts, not a package: they are imported here by path. Every
test runs on CPU with the tiny network, 64 + 64 points and 64 x 64 cameras on the cube task.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
import torch.distributions as D
from conftest import (
    AGENT_TEST_POINTS,
    CorruptAtStep,
    assert_same_seed_same_losses,
    load_agent,
    small_args,
    train_resume_reload,
)

import nonprehensile_gym  # noqa: F401

hacman, hysac = load_agent("hacman"), load_agent("hysac")
HYBRID_AGENTS = ["hacman", "hysac", "diff_hysac", "con_hysac", "hybrid_diff_td3", "hybrid_con_td3"]
TD3_AGENTS, SAC_AGENTS = ["hacman", "hybrid_diff_td3", "hybrid_con_td3"], ["hysac", "diff_hysac", "con_hysac"]
N = AGENT_TEST_POINTS  # the test setting of conftest.small_args




# ----------------------------------------------------------------------------------- the network
@pytest.mark.parametrize("net", ["paper", "small", "tiny"])
def test_fast_backbone_equals_plain_backbone(net):
    """The fast path (shared geometry, ragged ball query, last layer on the requested rows only)
    gives the plain padded path's features and gradients."""
    torch.manual_seed(0)
    backbone = hacman.Backbone(net, N)
    points = torch.rand(3, 2 * N, 3) * torch.tensor([0.45, 0.54, 0.1]) + torch.tensor([0.275, -0.27, 0.06])
    points[:, :N] = points[:, :N] * 0.2 + 0.4  # a compact object among the background
    points[:, N - 5 : N] = points[:, :5]  # padding by repetition, as the env does
    flow = torch.zeros_like(points)
    flow[:, :N] = torch.randn(3, N, 3) * 0.1
    plain = backbone(points, flow)  # geometry computed inside, padded neighbourhoods, every row
    geo = hacman.geometry(points, N, net)
    fast = backbone(points, flow, geo)
    assert plain.shape == fast.shape == (3, N, backbone.feature_dim)
    torch.testing.assert_close(fast, plain, rtol=1e-5, atol=1e-6)
    rows = torch.randint(0, N, (3, 4))
    torch.testing.assert_close(
        backbone(points, flow, geo, rows=rows), hacman.gather(plain, rows), rtol=1e-5, atol=1e-6
    )
    grads = []
    for g in (None, geo):
        backbone.zero_grad()
        (backbone(points, flow, g) ** 2).sum().backward()
        grads.append(torch.cat([p.grad.flatten() for p in backbone.parameters()]))
    torch.testing.assert_close(grads[1], grads[0], rtol=1e-4, atol=1e-5)


def test_paper_backbone_has_hacmans_size():
    assert 1.3e6 < sum(p.numel() for p in hacman.Backbone("paper", 400).parameters()) < 1.45e6


def test_buffer_keeps_xyz_and_flow_within_a_quarter_millimetre():
    """Anywhere in the crop (its 8 corners included: up to 0.5 m above the bin's centre) within 0.25 mm;
    within 0.25 m of the bin's centre (where the object is) within 2^-13 m = 0.12 mm, which needs the
    centre subtracted before float16 (absolute x = 0.5 m would round by up to 0.24 mm)."""
    from nonprehensile_gym.observation import CROP_HIGH, CROP_LOW

    rb = hacman.ReplayBuffer(10, N, 1, "cpu")
    rng = np.random.default_rng(0)
    points = hacman.BIN_CENTER + rng.uniform(-0.27, 0.27, (2 * N, 3)) * [1, 1, 0.9] + [0, 0, 0.2]
    corners = np.array([[(CROP_LOW, CROP_HIGH)[(c >> k) & 1][k] for k in range(3)] for c in range(8)])
    points[N : N + 8] = corners  # background rows
    points = points.astype(np.float32)
    flow = np.concatenate([rng.uniform(-0.5, 0.5, (N, 3)), np.zeros((N, 3))]).astype(np.float32)
    i = rb.add_obs(points, flow)
    p, f = rb.observations(np.array([i]))
    error = np.abs(p[0].numpy() - points)
    assert error.max() <= 2.5e-4
    near = np.abs(points - hacman.BIN_CENTER).max(1) < 0.25
    assert near.sum() > N // 4 and error[near].max() <= 2.0**-13 + 1e-7  # (+ float32 rounding)
    assert np.abs(f[0].numpy() - flow).max() <= 2.5e-4


# ----------------------------------------------------------------------------------- the math
def test_hysac_critic_target_and_actor_loss_equal_hand_computed_values():
    # batch of 2, N = 2 points. Sample 0: pi_loc = (1/4, 3/4), Q' = (-1, -2), log pi_m = (0.5, -0.5).
    logits = torch.tensor([[0.0, math.log(3.0)], [0.0, 0.0]])
    q = torch.tensor([[-1.0, -2.0], [0.0, -1.0]])
    motion_log_prob = torch.tensor([[0.5, -0.5], [0.0, 0.0]])
    alpha_loc, alpha_m, gamma = 0.1, 0.2, 0.9
    # V_0 = 1/4 (-1 - 0.1 ln(1/4) - 0.2 * 0.5) + 3/4 (-2 - 0.1 ln(3/4) + 0.2 * 0.5)
    #     = 1/4 (-0.9613706) + 3/4 (-1.8712318) = -1.6437665;  y_0 = -0.3 + 0.9 V_0 = -1.7793898
    # sample 1 terminated: y_1 = r_1 = -0.1
    y = hysac.soft_target(
        torch.tensor([-0.3, -0.1]),
        torch.tensor([0.0, 1.0]),
        logits,
        q,
        motion_log_prob,
        alpha_loc,
        alpha_m,
        gamma,
    )
    torch.testing.assert_close(y, torch.tensor([-1.7793898, -0.1]))
    # J_0 = -V_0 = 1.6437665; J_1 = 1/2 (0.1 ln(1/2) - 0) + 1/2 (0.1 ln(1/2) + 1) = 0.4306853; mean 1.0372259
    loss, log_pi = hysac.hysac_actor_loss(logits, q, motion_log_prob, alpha_loc, alpha_m)
    torch.testing.assert_close(loss, torch.tensor(1.0372259))
    torch.testing.assert_close(log_pi.exp(), torch.tensor([[0.25, 0.75], [0.5, 0.5]]))


def test_hysac_sums_over_points_not_means():
    """Adding a zero-probability point changes nothing: the loss is the pi-weighted sum over the
    points (a mean over the points' weighted terms, .mean(-1), would divide by 3 instead of 2)."""
    logits = torch.tensor([[0.0, 1.0, -1e9]])
    q = torch.tensor([[-1.0, -2.0, -5.0]])
    lp = torch.tensor([[0.3, 0.1, 0.0]])
    loss3, _ = hysac.hysac_actor_loss(logits, q, lp, 0.1, 0.1)
    loss2, _ = hysac.hysac_actor_loss(logits[:, :2], q[:, :2], lp[:, :2], 0.1, 0.1)
    torch.testing.assert_close(loss3, loss2)


def test_tanh_gaussian_log_prob_matches_torch_distributions_with_the_jacobian():
    torch.manual_seed(0)
    mean, log_std = torch.randn(5, 7, 3) * 0.5, torch.rand(5, 7, 3) * 2 - 1.5
    u = mean + log_std.exp() * torch.randn(5, 7, 3)
    u = u.clamp(-2.5, 2.5)  # away from the float32 saturation of atanh
    reference = D.TransformedDistribution(D.Normal(mean, log_std.exp()), [D.TanhTransform()])
    expected = reference.log_prob(torch.tanh(u)).sum(-1)
    ours = hysac.tanh_gaussian_log_prob(u, mean, log_std)
    torch.testing.assert_close(ours, expected, rtol=1e-4, atol=2e-4)
    # the Jacobian term matters: without it the log-density is that of the Gaussian
    assert (ours - D.Normal(mean, log_std.exp()).log_prob(u).sum(-1)).abs().min() > 1e-3
    a, logp = hysac.sample_motion(mean, log_std)
    assert a.shape == (5, 7, 3) and logp.shape == (5, 7) and a.abs().max() <= 1.0


@pytest.mark.parametrize("entropy_low", [True, False])
def test_temperature_losses_move_each_temperature_the_right_way(entropy_low):
    """An entropy below its target raises its temperature; above it, lowers it."""
    n = 16
    log_alpha_loc = torch.tensor(math.log(0.1), requires_grad=True)
    log_alpha_m = torch.tensor(math.log(0.1), requires_grad=True)
    logits = torch.zeros(4, n)
    if entropy_low:
        logits[:, 0] = 20.0  # location entropy ~ 0 < 0.4 log n
    motion_log_prob = torch.full(
        (4, n), 10.0 if entropy_low else -10.0
    )  # motion entropy -10 < -3, or 10 > -3
    log_pi = torch.log_softmax(logits, -1)
    loss_loc, loss_m = hysac.temperature_losses(
        log_alpha_loc, log_alpha_m, log_pi, motion_log_prob, 0.4 * math.log(n), -3.0
    )
    opt = torch.optim.SGD([log_alpha_loc, log_alpha_m], lr=0.01)
    (loss_loc + loss_m).backward()
    opt.step()
    sign = 1 if entropy_low else -1
    assert sign * (log_alpha_loc.item() - math.log(0.1)) > 0
    assert sign * (log_alpha_m.item() - math.log(0.1)) > 0


@pytest.mark.parametrize("name", TD3_AGENTS)
def test_hacman_target_equals_its_formula_on_a_hand_built_example(name):
    hacman = load_agent(name)  # the TD3 baselines carry their own copies of the target and the loss
    # sample 0: Q' = (-1, -2), T = 0.1: softmax(-10, -20) = (1 / (1 + e^-10), e^-10 / (1 + e^-10))
    #   V = -(1 + 2 e^-10) / (1 + e^-10) = -1.0000454; y = -0.2 + 0.99 V = -1.1900449
    # sample 1: terminated: y = r = -0.1; sample 2: Q' = -30 everywhere: y = -0.1 - 29.7 -> clamped to -20
    # sample 3: a positive target (impossible for rewards <= 0) is clamped to 0
    q = torch.tensor([[-1.0, -2.0], [-0.5, -0.5], [-30.0, -30.0], [0.0, 0.0]])
    y = hacman.td_target(
        torch.tensor([-0.2, -0.1, -0.1, 0.5]), torch.tensor([0.0, 1.0, 0.0, 1.0]), q, 0.99, 0.1
    )
    e = math.exp(-10)
    torch.testing.assert_close(y, torch.tensor([-0.2 - 0.99 * (1 + 2 * e) / (1 + e), -0.1, -20.0, 0.0]))
    # actor loss -sum_i softmax_i(Q1/T) Q1_i with fixed weights: gradient = -weights
    q1 = torch.tensor([[-1.0, -2.0]], requires_grad=True)
    loss, weights = hacman.hacman_actor_loss(q1, 0.1)
    loss.backward()
    torch.testing.assert_close(loss, torch.tensor((1 + 2 * e) / (1 + e)))
    torch.testing.assert_close(q1.grad, -weights)
    # HACMan's code differentiates through the weights too: dloss/dQ_i = -w_i (1 + (Q_i - V) / T),
    # positive (Q pushed down) at the point more than T below V
    q1 = torch.tensor([[-1.0, -1.05, -1.5]], requires_grad=True)
    loss, weights = hacman.hacman_actor_loss(q1, 0.1, weight_grad=True)
    loss.backward()
    v = (weights * q1).sum()
    torch.testing.assert_close(q1.grad, -weights * (1 + (q1 - v) / 0.1))
    assert q1.grad[0, 2] > 0 > q1.grad[0, 0]
    # target policy smoothing stays in the action box and within the noise clip of the target actor
    a = torch.rand(64, 8, 3) * 2 - 1
    smoothed = hacman.smoothed_target_motion(a, 0.2, 0.5)
    assert smoothed.abs().max() <= 1.0 and (smoothed - a).abs().max() <= 0.5 + 1e-6
    # ... and the noise is there, N(0, 0.2^2) clipped at 2.5 sigma (away from the box: std 0.197)
    torch.manual_seed(0)
    noise = hacman.smoothed_target_motion(torch.zeros(64, 64, 3), 0.2, 0.5)
    assert abs(noise.mean().item()) < 0.01 and 0.19 < noise.std().item() < 0.205


@pytest.mark.parametrize("name", TD3_AGENTS)
def test_location_rule_is_softmax_q_over_t_with_epsilon_uniform(name):
    """Training: location ~ 0.9 softmax(Q1 / 0.1) + 0.1 uniform (HACMan's rule, on the critic map of
    the actor's motions), with the motion of the chosen point; evaluation (rng None): argmax Q1."""
    agent = load_agent(name)
    args = dataclasses.replace(agent.Args(), net="tiny", num_points=N, bf16=False)
    B, q1 = 20_000, torch.linspace(0.0, -0.5, N).roll(5)  # the best point is point 5
    codes = torch.arange(N, dtype=torch.float32)[None, :, None].expand(B, N, 3) / N  # motion i / N at point i

    class Critic:  # the critic map Q1(s, i, a_i) = q1[i], whatever the state
        def backbone(self, points, flow, geo):
            return None

        def q1_map(self, feature, motion):
            assert torch.equal(motion, codes[: len(motion)])  # the critic map of the actor's motions
            return q1.expand(len(motion), N)

    def actor(points, flow, geo, **kwargs):
        return codes[: len(points)]

    points = torch.rand(B, 2 * N, 3) * 0.3
    torch.manual_seed(0)
    location, motion = agent.act(actor, Critic(), points, torch.zeros_like(points), args, np.random.default_rng(0))
    expected = 0.9 * torch.softmax(q1 / 0.1, 0) + 0.1 / N
    frequency = torch.from_numpy(np.bincount(location, minlength=N) / B)
    torch.testing.assert_close(frequency, expected.double(), rtol=0, atol=0.012)
    # the uniform tenth, where the softmax alone puts little: on the 32 lowest-Q points
    low = q1.argsort()[: N // 2]
    assert frequency[low].sum().item() == pytest.approx(expected[low].sum().item(), abs=0.01)
    assert frequency[low].sum().item() > torch.softmax(q1 / 0.1, 0)[low].sum().item() + 0.02  # 0.116 vs 0.073
    np.testing.assert_array_equal(motion, np.repeat(location[:, None] / N, 3, 1).astype(np.float32))
    location, motion = agent.act(actor, Critic(), points[:8], torch.zeros_like(points[:8]), args, None)
    assert np.all(location == 5) and np.all(motion == np.float32(5 / N))


@pytest.mark.parametrize("name", SAC_AGENTS)
def test_temperature_losses_equal_hand_computed_values(name):
    """CleanRL's form, on alpha (not log alpha): loss = mean_b -alpha (-H_b + target), here with
    pi_loc = (1/4, 3/4) and (1/2, 1/2), log pi_m = (0.5, -0.5) and (1, 0), alpha 0.1 and 0.2."""
    agent = load_agent(name)
    log_pi = torch.log(torch.tensor([[0.25, 0.75], [0.5, 0.5]]))
    motion_log_prob = torch.tensor([[0.5, -0.5], [1.0, 0.0]])
    log_alpha_loc = torch.tensor(math.log(0.1), requires_grad=True)
    log_alpha_m = torch.tensor(math.log(0.2), requires_grad=True)
    loss_loc, loss_m = agent.temperature_losses(log_alpha_loc, log_alpha_m, log_pi, motion_log_prob, 0.3, -3.0)
    neg_h = [0.25 * math.log(0.25) + 0.75 * math.log(0.75), math.log(0.5)]  # sum_i pi_i log pi_i
    m = [0.25 * 0.5 - 0.75 * 0.5, 0.5 * 1.0]  # sum_i pi_i log pi_m(a_i)
    expected_loc = sum(-0.1 * (x + 0.3) for x in neg_h) / 2
    expected_m = sum(-0.2 * (x - 3.0) for x in m) / 2
    torch.testing.assert_close(loss_loc, torch.tensor(expected_loc))
    torch.testing.assert_close(loss_m, torch.tensor(expected_m))
    (loss_loc + loss_m).backward()  # d/d log alpha of -alpha x is -alpha x: the loss itself
    torch.testing.assert_close(log_alpha_loc.grad, torch.tensor(expected_loc))
    torch.testing.assert_close(log_alpha_m.grad, torch.tensor(expected_m))


@pytest.mark.parametrize("name", SAC_AGENTS)
def test_the_update_differentiates_the_motion_entropy(name, tmp_path, monkeypatch):
    """Inside train(): the actor loss's motion log-likelihood has a gradient through the policy's
    LEARNED std (the pitfall: a detached or fixed-std log-prob gives the entropy term none), and the
    Q of the sampled motions one through their means; the location logits are the actor's."""
    agent = load_agent(name)
    monkeypatch.chdir(tmp_path)
    actors, calls, original = [], [], agent.hysac_actor_loss

    class Recorded(agent.Actor):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            actors.append(self)

    def checked(logits, min_qf_pi, motion_log_prob, alpha_loc, alpha_m):
        out = actors[0].motion.out.weight  # rows 0-2: the mean (or noise, or consistency output); 3-5: the std
        d_entropy, d_q = (
            torch.autograd.grad(y.sum(), out, retain_graph=True)[0] for y in (motion_log_prob, min_qf_pi)
        )
        calls.append((logits.requires_grad, float(d_entropy[3:].abs().sum()), float(d_q[:3].abs().sum())))
        return original(logits, min_qf_pi, motion_log_prob, alpha_loc, alpha_m)

    monkeypatch.setattr(agent, "Actor", Recorded)
    monkeypatch.setattr(agent, "hysac_actor_loss", checked)
    agent.train(small_args(agent, total_timesteps=90, learning_starts=60, utd=0.25))
    assert len(calls) >= 5 and all(logits and d_std > 0 and d_q > 0 for logits, d_std, d_q in calls)


@pytest.mark.parametrize("name", HYBRID_AGENTS)
def test_defaults_are_the_references(name):
    """REFERENCE.md sections 1 and 3 as each agent's defaults (the paper setting)."""
    agent = load_agent(name)
    args = agent.Args()
    assert (args.policy_lr, args.q_lr, args.batch_size, args.gamma, args.tau) == (1e-4, 1e-4, 64, 0.99, 0.005)
    assert (args.buffer_size, args.utd, args.learning_starts) == (1_000_000, 2.0, 10_000)
    if name in TD3_AGENTS:
        td3 = (args.policy_frequency, args.target_network_frequency, args.temperature, args.location_epsilon)
        assert td3 == (4, 4, 0.1, 0.1) and (args.policy_noise, args.noise_clip) == (0.2, 0.5)
    else:
        assert (args.target_entropy_m, args.target_entropy_loc_scale, args.autotune) == (-3.0, 0.4, True)
    if name != "hacman" and name != "hysac":  # the chains
        assert args.actor_grad_clip == 1.0
        assert getattr(args, "diffusion_steps", None) == 5 or getattr(args, "consistency_steps", None) == 2
    if name in ("diff_hysac", "con_hysac"):
        assert args.min_std == 0.05
    envs = agent.make_vector_env(small_args(agent), "defaults")
    assert envs.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP  # the loop's boundary rule
    envs.close()


@pytest.mark.parametrize("name", HYBRID_AGENTS)
def test_backbones_are_hacmans_and_separate(name):
    """PointNet++ as HACMan's (SA radii 0.2 / 0.4, sampling ratios 0.2 / 0.25, 3-NN interpolation),
    positions normalised per sample (centred, max |coordinate| 1) with the flow in the same units and
    the object mask from the row order; the actor's and the critic's backbones share no weight."""
    agent = load_agent(name)
    assert (agent.SA_RADII, agent.SA_RATIOS, agent.KNN) == ((0.2, 0.4), (0.2, 0.25), 3)
    torch.manual_seed(0)
    points = torch.rand(3, 2 * N, 3) * torch.tensor([[[0.4]], [[0.2]], [[0.1]]]) + torch.tensor([0.4, -0.1, 0.06])
    flow = torch.randn(3, 2 * N, 3) * 0.05
    pos, x = agent.normalise(points, flow, N)
    torch.testing.assert_close(pos.mean(1), torch.zeros(3, 3), rtol=0, atol=1e-6)
    torch.testing.assert_close(pos.abs().amax(dim=(1, 2)), torch.ones(3))
    scale = (points - points.mean(1, keepdim=True)).abs().amax(dim=(1, 2), keepdim=True)
    torch.testing.assert_close(x[..., 1:], flow / scale)
    assert torch.all(x[:, :N, 0] == 1) and torch.all(x[:, N:, 0] == 0)
    actor, critic = agent.Actor("small", N), agent.TwinCritic("small", N)
    assert not {id(q) for q in actor.parameters()} & {id(q) for q in critic.parameters()}


def test_hysac_log_std_is_bounded_to_cleanrls_range():
    """log-std in [-5, 2] (CleanRL's soft bound), reached at the extremes of the raw output."""
    actor = hysac.Actor("tiny", N)
    points = torch.rand(2, 2 * N, 3) * 0.3
    for raw, bound in ((1e4, hysac.LOG_STD_MAX), (-1e4, hysac.LOG_STD_MIN)):
        with torch.no_grad():
            actor.motion.out.bias[3:] = raw
            actor.motion.out.weight[3:] = 0.0
            _, _, log_std = actor(points, torch.zeros_like(points))
        assert torch.all(log_std == bound)
    assert (hysac.LOG_STD_MIN, hysac.LOG_STD_MAX) == (-5, 2)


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


@pytest.mark.parametrize("name", HYBRID_AGENTS)
def test_buffer_never_stores_a_boundary_or_physics_error_transition(name, vector_steps):
    """Every agent's store_transitions on the same real vector-env steps stores exactly the
    within-episode transitions, in order, each with its own observation and next observation
    (within the float16 rounding of the buffer): built here independently of the agent's code."""
    agent = load_agent(name)
    obs, steps = vector_steps
    rb = agent.ReplayBuffer(1000, N, 2, "cpu")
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
        agent.store_transitions(rb, obs_ids, prev_done, next_obs, location, motion, rewards, terminations, infos)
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


@pytest.mark.parametrize("name", HYBRID_AGENTS)
def test_buffer_ring_wraps_without_serving_an_overwritten_observation(name):
    """A buffer of 8 transitions (13 observation slots) through 300 vector steps of 2 workers with
    episodes of 1-4 steps: after every step each transition it holds serves its own observation and
    next observation (never a slot overwritten since), it keeps most of the last 8, and its saved
    state samples what it did."""
    agent = load_agent(name)
    rb = agent.ReplayBuffer(8, N, 2, "cpu")
    rng = np.random.default_rng(0)
    count = 0

    def observation():  # a fresh observation, numbered exactly in the flow (k / 256 is exact in float16)
        nonlocal count
        count += 1
        points = (agent.BIN_CENTER + rng.uniform(-0.2, 0.2, (2 * N, 3))).astype(np.float32)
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
        agent.store_transitions(
            rb, obs_ids, prev_done, next_obs, rng.integers(0, N, 2), rng.uniform(-1, 1, (2, 3)),
            np.full(2, -0.1, np.float32), terminations, {},
        )  # fmt: skip
        prev_done = terminations | truncations
        held = np.arange(rb.start, rb.end) % rb.size
        served = list(zip(number(rb.obs_id[held]), number(rb.next_obs_id[held]), strict=True))
        assert served == expected[rb.start : rb.end]
    assert rb.obs_written > 10 * rb.obs_slots and rb.end == len(expected) > 10 * rb.size
    assert len(rb) >= rb.size // 2  # observations are dropped with their transitions, not much more
    restored = agent.ReplayBuffer(8, N, 2, "cpu")
    restored.load_state_dict(rb.state_dict())
    a, b = rb.sample(16, np.random.default_rng(1)), restored.sample(16, np.random.default_rng(1))
    for key in ("location", "motion", "reward", "terminated"):
        assert torch.equal(a[key], b[key])
    for key in ("obs", "next_obs"):
        assert all(torch.equal(x, y) for x, y in zip(a[key], b[key], strict=True))


# ----------------------------------------------------------------------------------- end to end
@pytest.mark.parametrize("name", ["hacman", "hysac"])
def test_trains_saves_resumes_reloads_and_evaluates(name, tmp_path, monkeypatch):
    """A run with a checkpoint at step 160; a second run resumed from that checkpoint continues
    with exactly the losses the uninterrupted run had; the saved model reloads and evaluates."""
    agent = load_agent(name)
    monkeypatch.chdir(tmp_path)
    full, _ = train_resume_reload(agent, name, tmp_path, checkpoint_every=160, total_timesteps=240)
    assert any("actor_loss" in r for r in full["losses"])


@pytest.mark.parametrize("name", ["hacman", "hysac"])
def test_a_two_worker_run_resumes_from_its_checkpoint_in_a_fresh_process(name, tmp_path, monkeypatch):
    """2 workers (an async vector env) and a buffer that wraps (48 transitions for 200 steps): a run
    resumed from its checkpoint in another interpreter continues with the uninterrupted run's
    losses, so the workers' observation ids, the ring and every generator are in the checkpoint."""
    import json
    import shutil
    import subprocess
    import sys

    agent = load_agent(name)
    monkeypatch.chdir(tmp_path)
    kw = dict(num_envs=2, buffer_size=48, total_timesteps=200, learning_starts=40, utd=0.25, checkpoint_every=120)
    full = agent.train(small_args(agent, **kw))
    checkpoint = tmp_path / "checkpoint_120.pt"
    shutil.copy(Path(full["run_dir"]) / "checkpoint.pt", checkpoint)
    at = torch.load(checkpoint, weights_only=False)["num_updates"]
    after = [r for r in full["losses"] if r["update"] > at]
    code = (
        "import json, sys; sys.path.insert(0, %r)\n"
        "from conftest import load_agent, small_args\n"
        "agent = load_agent(%r)\n"
        "out = agent.train(small_args(agent, resume=%r, **%r))\n"
        "print(json.dumps(out['losses']))\n"
    ) % (str(Path(__file__).parent), name, str(checkpoint), kw)
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, cwd=tmp_path)
    resumed = json.loads(out.stdout.strip().splitlines()[-1])
    assert len(after) >= 5 and resumed == json.loads(json.dumps(after))


@pytest.mark.parametrize("name", ["hacman", "hysac"])
def test_same_seed_gives_identical_first_losses(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert_same_seed_same_losses(load_agent(name))


@pytest.mark.parametrize("name", ["hacman", "hysac"])
def test_help_lists_the_issue_fields_and_cpu_preset_overrides(name, capsys):
    agent = load_agent(name)
    fields = {f.name for f in dataclasses.fields(agent.Args)}
    required = [
        "exp_name",
        "seed",
        "torch_deterministic",
        "cuda",
        "track",
        "wandb_project_name",
        "wandb_entity",
        "capture_video",
        "env_id",
        "total_timesteps",
        "num_envs",
        "buffer_size",
        "gamma",
        "tau",
        "batch_size",
        "learning_starts",
        "policy_lr",
        "q_lr",
        "policy_frequency",
        "target_network_frequency",
        "utd",
        "net",
        "num_points",
        "object_set",
        "eval_every",
        "eval_episodes",
        "save_model",
        "checkpoint_every",
        "resume",
        "load_model",
        "eval_only",
    ]
    assert set(required) <= fields
    paper = agent.parse_args([])
    assert (
        paper.policy_lr,
        paper.batch_size,
        paper.gamma,
        paper.tau,
        paper.buffer_size,
        paper.utd,
        paper.learning_starts,
        paper.num_points,
        paper.env_id,
    ) == (1e-4, 64, 0.99, 0.005, 1_000_000, 2.0, 10_000, 400, "PoseAlign6D-v0")
    cpu = agent.parse_args(["--preset", "cpu", "--utd", "1.0"])
    assert cpu.net == "tiny" and cpu.num_points == 200 and cpu.utd == 1.0
    with pytest.raises(SystemExit) as exit_info:
        agent.parse_args(["--help"])
    assert exit_info.value.code == 0
    shown = capsys.readouterr().out
    missing = [f for f in required if f"--{f.replace('_', '-')}" not in shown]
    assert not missing, f"--help does not list {missing}"
    for bad in (["--preset", "gpu"], ["--preset=gpu"], ["--preset"]):  # a clear error, not a KeyError
        with pytest.raises(SystemExit, match="--preset must be one of paper, cpu"):
            agent.parse_args(bad)


def x86_cpu_flags() -> set[str] | None:
    """The CPU's feature flags from /proc/cpuinfo (Linux on x86), or None where there are none."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
    except OSError:
        return None
    flags = next((line.split(":", 1)[1].split() for line in lines if line.startswith("flags")), None)
    return set(flags) if flags else None


@pytest.mark.parametrize("name", HYBRID_AGENTS)
def test_the_cpu_preset_uses_bf16_only_where_the_cpu_computes_it(name):
    """Emulated bf16 autocast is ~10x slower than float32 (native_bf16's docstring: an AVX2-only AMD
    EPYC), so the CPU preset asks for it only where the CPU computes bf16: checked against the CPU's
    own flags, not PyTorch's judgement. oneDNN's bf16 needs avx512_core (AVX512 F, BW, VL, DQ; AMX
    CPUs have it) or AVX-NE-CONVERT. An explicit flag still wins."""
    flags = x86_cpu_flags()
    if flags is None:
        pytest.skip("no x86 flags in /proc/cpuinfo to check against")
    native = {"avx512f", "avx512bw", "avx512vl", "avx512dq"} <= flags or "avx_ne_convert" in flags
    agent = load_agent(name)
    assert agent.native_bf16() == native
    assert agent.parse_args(["--preset", "cpu"]).bf16 == native
    assert agent.parse_args(["--preset", "cpu", "--no-bf16"]).bf16 is False
    assert agent.parse_args(["--preset", "cpu", "--bf16"]).bf16 is True


@pytest.mark.parametrize("name", HYBRID_AGENTS)
def test_saved_arguments_are_the_defaults_of_load_model_and_resume(name, tmp_path):
    """`--load-model PATH --eval-only` of a `--preset cpu` model must build the model's network on
    the model's task (not the paper net on PoseAlign6D-v0, which would not even load the weights);
    a flag given on the command line still overrides the saved value."""
    agent = load_agent(name)
    saved = small_args(agent, num_points=48, eval_episodes=3, seed=5)
    path = tmp_path / "model.cleanrl_model"
    torch.save({"args": vars(saved)}, path)
    args = agent.parse_args(["--load-model", str(path), "--eval-only", "--eval-episodes", "7", "--save-model"])
    assert (args.net, args.num_points, args.env_id, args.seed) == ("tiny", 48, "PoseAlignCubePlanar-v0", 5)
    assert (args.eval_episodes, args.save_model, args.eval_only) == (7, True, True)  # given: kept
    assert args.load_model == str(path) and args.resume is None
    args = agent.parse_args(["--resume", str(path), "--total-timesteps", "999"])
    assert (args.resume, args.total_timesteps, args.num_points, args.utd) == (str(path), 999, 48, saved.utd)
    args = agent.parse_args(["--load-model", str(path), "--preset", "paper"])  # the saved values stay
    assert (args.preset, args.net, args.num_points) == (saved.preset, "tiny", 48)
    assert agent.parse_args(["--net", "small"]).num_points == agent.Args().num_points  # nothing saved


@pytest.mark.parametrize("name", ["hacman", "hysac"])
def test_resume_refuses_a_buffer_of_another_size(name):
    """The stored transitions index observation rings of the saved sizes: other sizes would mix up
    next observations silently."""
    agent = load_agent(name)
    rb = agent.ReplayBuffer(100, N, 1, "cpu")
    rb.add_obs(np.zeros((2 * N, 3), np.float32), np.zeros((2 * N, 3), np.float32))
    agent.ReplayBuffer(100, N, 1, "cpu").load_state_dict(rb.state_dict())
    with pytest.raises(ValueError, match="--buffer-size"):
        agent.ReplayBuffer(50, N, 1, "cpu").load_state_dict(rb.state_dict())
    with pytest.raises(ValueError, match="--num-envs"):  # more envs: more observation slots
        agent.ReplayBuffer(100, N, 2, "cpu").load_state_dict(rb.state_dict())


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
@pytest.mark.parametrize("name", HYBRID_AGENTS)
def test_max_pool_is_amax_with_amax_gradient_ties_included(name, dtype):
    """The fast pool of the backbones is x.amax(dim) in value and gradient, bit for bit, also where
    several rows tie for the maximum (the gradient is split evenly among them, as amax's)."""
    agent = load_agent(name)
    torch.manual_seed(0)
    x = torch.relu(torch.randn(4, 50, 16)).to(dtype)
    x[:, 10:13, :4] = x[:, :, :4].amax(1, keepdim=True) + 1  # a three-way tie for the maximum
    grad = torch.randn(4, 16).to(dtype)
    a, b = x.clone().requires_grad_(True), x.clone().requires_grad_(True)
    ya, yb = agent.max_pool(a, 1), b.amax(1)
    assert torch.equal(ya, yb)
    ya.backward(grad), yb.backward(grad)
    assert torch.equal(a.grad, b.grad)
    assert torch.equal(a.grad[:, 10, :4], grad[:, :4] / 3)


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
@pytest.mark.parametrize("name", HYBRID_AGENTS)
def test_segment_max_is_scatter_reduce_amax_with_its_gradient_ties_included(name, dtype):
    """The set-abstraction pool over a ball's neighbours (ragged edges) is scatter_reduce(amax) in
    value and gradient, bit for bit, also where several neighbours tie for a segment's maximum."""
    agent = load_agent(name)
    torch.manual_seed(0)
    segment = torch.sort(torch.randint(0, 7, (60,)))[0]
    segment[:7] = torch.arange(7)  # every segment holds at least one row, as every ball its centre
    segment = torch.sort(segment)[0]
    x = torch.relu(torch.randn(60, 16)).to(dtype)
    first = (segment == 3).nonzero()[0, 0]
    x[first : first + 2, :4] = x[segment == 3, :4].amax(0) + 1  # a tie for segment 3's maximum
    grad = torch.randn(7, 16).to(dtype)
    a, b = x.clone().requires_grad_(True), x.clone().requires_grad_(True)
    ya = agent.segment_max(a, segment, 7)
    index = segment[:, None].expand_as(b)
    yb = torch.full((7, 16), float("-inf"), dtype=dtype).scatter_reduce(0, index, b, "amax")
    assert torch.equal(ya, yb)
    ya.backward(grad), yb.backward(grad)
    assert torch.equal(a.grad, b.grad)
    assert torch.equal(a.grad[first, :4], grad[3, :4] / 2)


@pytest.mark.parametrize("name", HYBRID_AGENTS)
def test_ball_query_is_the_first_max_neighbours_within_the_radius(name):
    """The edge-list ball query equals its definition on a (B, M, P) mask, the first MAX_NEIGHBOURS
    source points in index order within the radius, also where the cap binds (a dense cluster)."""
    agent = load_agent(name)
    torch.manual_seed(0)
    src = torch.rand(3, 300, 3)
    src[1, 50:200] = src[1, 0] + 0.01 * torch.randn(150, 3)  # 151 points within 0.1 of point 0
    ctr = agent.gather(src, agent.farthest_point_sampling(src, 40))
    within = torch.cdist(ctr, src) <= 0.1
    keep = within & (within.cumsum(-1) <= agent.MAX_NEIGHBOURS)
    b, m, n = agent.ball_query(ctr, src, 0.1)
    assert (torch.bincount(b * 40 + m).max() == agent.MAX_NEIGHBOURS) and within.sum(-1).max() > 100
    for got, want in zip((b, m, n), keep.nonzero(as_tuple=True)):
        assert torch.equal(got, want)


@pytest.mark.parametrize("name", HYBRID_AGENTS)
def test_farthest_point_sampling_follows_its_definition(name):
    """Each centre is the point farthest from the centres before it (squared distance written as
    ((p - c) ** 2).sum(-1)); the first is row 0."""
    agent = load_agent(name)
    torch.manual_seed(0)
    pos = torch.rand(4, 120, 3)
    got = agent.farthest_point_sampling(pos, 30)
    dist = torch.full((4, 120), float("inf"))
    far = torch.zeros(4, dtype=torch.long)
    for j in range(30):
        assert torch.equal(got[:, j], far)
        dist = torch.minimum(dist, ((pos - pos[torch.arange(4), far][:, None]) ** 2).sum(-1))
        far = dist.argmax(-1)


@pytest.mark.parametrize("name", ["hacman", "hybrid_diff_td3", "hybrid_con_td3"])
def test_q1_map_is_the_first_critic_head(name):
    """HybridTD3's location rule and actor loss read Q1 alone: q1_map skips the Q2 head and
    gives Q1 of heads() bit for bit."""
    agent = load_agent(name)
    torch.manual_seed(0)
    critic = agent.TwinCritic("tiny", N)
    feature, motion = torch.randn(2, N, critic.backbone.feature_dim), torch.rand(2, N, 3) * 2 - 1
    assert torch.equal(critic.q1_map(feature, motion), critic.heads(feature, motion)[0])


@pytest.mark.parametrize("name", HYBRID_AGENTS)
def test_take_rows_and_gather_are_advanced_indexing(name):
    """take_rows and gather give x[b, p] exactly, with its gradient (float32) and, in bf16, a gradient
    at least as close to the float64 sum as advanced indexing's own."""
    agent = load_agent(name)
    torch.manual_seed(0)
    B, P, C, E = 4, 30, 8, 500
    b, p = torch.randint(0, B, (E,)), torch.randint(0, P, (E,))  # rows gathered many times, as a ball's
    idx = torch.randint(0, P, (B, 7, 3))
    g = torch.randn(E, C)
    want = torch.zeros(B * P, C, dtype=torch.float64).index_add_(0, b * P + p, g.double()).view(B, P, C)
    errors = []
    for dtype in (torch.float32, torch.bfloat16):
        x = torch.randn(B, P, C).to(dtype).requires_grad_()
        got = agent.take_rows(x, b * P + p)
        assert torch.equal(got, x[b, p])
        assert torch.equal(agent.gather(x, idx), x[torch.arange(B)[:, None, None], idx])
        grads = []
        for out in (got, x[b, p]):
            x.grad = None
            out.backward(g.to(dtype))
            grads.append(x.grad.double())
        if dtype == torch.float32:
            assert torch.equal(grads[0], grads[1])
        else:
            errors = [(grad - want).abs().max() for grad in grads]
    assert errors[0] <= errors[1]
