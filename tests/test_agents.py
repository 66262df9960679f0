"""The reference agents' promises: agents/hacman.py (HACMan's HybridTD3) and agents/hysac.py (HySAC),
and the pinned first losses of every agent (a refactor changes no number).

Every test runs on CPU with the tiny network, 64 + 64 points and 64 x 64 cameras on the cube task.
The library under the agents has its own tests: test_pointnet.py, test_buffer.py, test_cli.py.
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
    assert_same_seed_same_losses,
    load_agent,
    small_args,
    train_resume_reload,
)

import nonprehensile_gym  # noqa: F401
from nonprehensile_rl.envs import make_vector_env

hacman, hysac = load_agent("hacman"), load_agent("hysac")
HYBRID_AGENTS = ["hacman", "hysac", "diff_hysac", "con_hysac", "hybrid_diff_td3", "hybrid_con_td3"]
TD3_AGENTS, SAC_AGENTS = ["hacman", "hybrid_diff_td3", "hybrid_con_td3"], ["hysac", "diff_hysac", "con_hysac"]
N = AGENT_TEST_POINTS  # the test setting of conftest.small_args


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


@pytest.mark.slow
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
    """The task's and the paper's hyperparameters (docs/reference.md) as each agent's defaults (the paper setting)."""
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
    envs = make_vector_env(small_args(agent), "defaults")
    assert envs.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP  # the loop's boundary rule
    envs.close()


@pytest.mark.parametrize("name", HYBRID_AGENTS)
def test_actor_and_critic_backbones_are_separate(name):
    """The actor's and the critic's backbones share no weight (HACMan's separate backbones)."""
    agent = load_agent(name)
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


# ----------------------------------------------------------------------------------- end to end
@pytest.mark.slow
@pytest.mark.parametrize("name", ["hacman", "hysac"])
def test_trains_saves_resumes_reloads_and_evaluates(name, tmp_path, monkeypatch):
    """A run with a checkpoint at step 160; a second run resumed from that checkpoint continues
    with exactly the losses the uninterrupted run had; the saved model reloads and evaluates."""
    agent = load_agent(name)
    monkeypatch.chdir(tmp_path)
    full, _ = train_resume_reload(agent, name, tmp_path, checkpoint_every=160, total_timesteps=240)
    assert any("actor_loss" in r for r in full["losses"])


@pytest.mark.slow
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


@pytest.mark.slow
@pytest.mark.parametrize("name", ["hacman", "hysac"])
def test_same_seed_gives_identical_first_losses(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert_same_seed_same_losses(load_agent(name))


@pytest.mark.parametrize("name", ["hacman", "hybrid_diff_td3", "hybrid_con_td3"])
def test_q1_map_is_the_first_critic_head(name):
    """HybridTD3's location rule and actor loss read Q1 alone: q1_map skips the Q2 head and
    gives Q1 of heads() bit for bit."""
    agent = load_agent(name)
    torch.manual_seed(0)
    critic = agent.TwinCritic("tiny", N)
    feature, motion = torch.randn(2, N, critic.backbone.feature_dim), torch.rand(2, N, 3) * 2 - 1
    assert torch.equal(critic.q1_map(feature, motion), critic.heads(feature, motion)[0])




@pytest.mark.slow
@pytest.mark.parametrize("name", ["hacman", "hysac"])
def test_a_stochastic_evaluation_is_reproducible_and_leaves_the_run_as_it_was(name, tmp_path, monkeypatch):
    """--eval-mode stochastic evaluates the policy as it explores (HACMan: softmax(Q1 / T) with
    epsilon; HySAC: sampled location and motion), each episode seeded by its reset seed in forked
    generators: the same numbers twice, other numbers than the deterministic policy's, and the
    training run's losses exactly those of a run that evaluates deterministically."""
    agent = load_agent(name)
    monkeypatch.chdir(tmp_path)
    kw = dict(total_timesteps=120, learning_starts=60, utd=0.25, eval_every=60, eval_episodes=3)
    deterministic = agent.train(small_args(agent, **kw))
    stochastic = agent.train(small_args(agent, eval_mode="stochastic", **kw))
    assert stochastic["losses"] == deterministic["losses"] and len(deterministic["losses"]) >= 10
    distances = lambda run: [res["train"]["distance"] for _, res in run["eval"]]  # noqa: E731
    assert distances(stochastic) != distances(deterministic)
    again = agent.train(small_args(agent, eval_mode="stochastic", **kw))
    assert distances(again) == distances(stochastic)


def test_an_evaluation_records_the_episodes_a_diverged_simulation_ended():
    """The physics' failures are told apart from the policy's: an episode that a diverged simulation
    ended carries the env's message in ``physics_error`` (the others ""), so that its final distance,
    read from the broken state, is never taken for the policy's miss."""
    from nonprehensile_rl.evaluation import evaluate

    args = small_args(hysac, eval_episodes=2)
    envs: dict = {}
    calls = []

    def policy(points, flow, rng):  # corrupts the object's velocity on the first poke of the second episode
        calls.append(len(calls))
        if len(calls) == 11:  # the first episode runs its 10 pokes (the cube's goal is far enough)
            envs["train"].unwrapped.task.physics.data.qvel[6] = np.nan
        return np.zeros(1, np.int64), np.zeros((1, 3), np.float32)

    result = evaluate(policy, args, "cpu", envs)["train"]
    assert result["physics_error"][0] == "" and result["pokes"] == [10, 1]
    assert "non-finite" in result["physics_error"][1] or "BAD" in result["physics_error"][1]
    assert result["success"][1] == 0.0


def test_a_training_run_counts_the_episodes_a_diverged_simulation_ended(tmp_path, monkeypatch):
    """Training says when the physics fails: an episode whose simulation diverged (the object's
    velocity made non-finite before one poke) is counted in the run's ``physics_errors``, charted, and
    its transition is not stored; the buffer holds every other transition."""
    import nonprehensile_rl.run as run_module

    made = {}

    def make_and_corrupt(args, run_name):
        envs = make_vector_env(args, run_name)
        step, calls = envs.step, []

        def corrupting_step(actions):
            calls.append(None)
            if len(calls) == 5:  # within the first episode (10 pokes), before learning starts
                envs.envs[0].unwrapped.task.physics.data.qvel[6] = np.nan
            result = step(actions)
            _, _, terminated, truncated, infos = result
            # a transition is due unless this step only reset the env or its simulation diverged
            made["due"] = made.get("due", 0) + int(not made.get("done", False) and "physics_error" not in infos)
            made["done"] = bool(terminated[0] or truncated[0])
            return result

        envs.step = corrupting_step
        return envs

    monkeypatch.setattr(run_module, "make_vector_env", make_and_corrupt)
    monkeypatch.chdir(tmp_path)
    args = small_args(hysac, total_timesteps=30, learning_starts=30, eval_episodes=1, checkpoint_every=30)
    out = hysac.train(args)
    assert out["physics_errors"] == 1
    saved = torch.load(Path(out["run_dir"]) / "checkpoint.pt", weights_only=False)
    assert saved["physics_errors"] == 1
    # 30 steps: 1 diverged (step 5) and 3 that only reset the env (6, 17, 28: after 5 and two 10-poke episodes)
    assert len(saved["buffer"]["location"]) == made["due"] == 30 - 1 - 3


def test_an_evaluation_records_the_face_each_episode_ended_on():
    """``final_tilt_deg`` is the angle between the object's final up direction and the goal's (object
    frame, deg), read at the episode's end, not at its start: the policy tips the cube onto a side
    before its first poke, and the record is the final state's, which the env still holds."""
    from nonprehensile_gym.geometry import quat_multiply, tilt_angle
    from nonprehensile_rl.evaluation import evaluate

    args = small_args(hysac, env_id="PoseAlignCubePlanar-v0", eval_episodes=1)  # goal on the start's face
    envs: dict = {}
    start = []

    def policy(points, flow, rng):
        task = envs["train"].unwrapped.task
        if not start:  # a quarter turn about world x, lifted clear of the floor: it lands on a side
            q = task.physics.object_quaternion()
            start.append(q)
            side = quat_multiply(np.array([np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0]), q)
            task.physics.set_object_pose(task.physics.object_position() + [0.0, 0.0, 0.03], side)
        return np.zeros(1, np.int64), np.zeros((1, 3), np.float32)

    (tilt,) = evaluate(policy, args, "cpu", envs)["train"]["final_tilt_deg"]
    info = envs["train"].unwrapped.task.info()
    final, goal = info["object_pose"][3:], info["goal_pose"][3:]
    assert np.degrees(tilt_angle(start[0], final)) > 45  # it ended on another face than it started on
    assert tilt == round(float(np.degrees(tilt_angle(final, goal))), 2)
    assert tilt > 45 and np.degrees(tilt_angle(start[0], goal)) < 1  # so the start's tilt would not pass
