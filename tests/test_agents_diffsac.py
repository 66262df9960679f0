"""The promises of agents/diffsac.py: DiffSAC (a K-step diffusion actor in SAC) and its Gaussian switch.

Every test runs on CPU with tiny widths; the end-to-end ones on InvertedPendulum-v5, whose random episodes
end by termination within a few steps (so the boundary rule is exercised).
"""

from __future__ import annotations

import dataclasses
import math
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
import torch.distributions as D
from conftest import load_agent

diffsac = load_agent("diffsac")
OBS, ACT = 5, 3
SCALE, BIAS = np.array([2.0, 1.0, 0.5], np.float32), np.array([0.0, 0.5, -0.25], np.float32)


def tiny_actor(K=5, learn_std=True, min_std=0.1, seed=0):
    torch.manual_seed(seed)
    return diffsac.DiffusionActor(OBS, ACT, SCALE, BIAS, K=K, hidden_dim=16, min_std=min_std, learn_std=learn_std)


def small_args(**overrides):
    """The CPU test setting: tiny widths, a short run with little warm-up."""
    kw = dict(env_id="InvertedPendulum-v5", total_timesteps=300, learning_starts=100, batch_size=32, hidden_dim=16,
              diffusion_steps=3, eval_every=0, eval_episodes=2, log_every=10, torch_threads=1, cuda=False)  # fmt: skip
    kw.update(overrides)
    return dataclasses.replace(diffsac.Args(), **kw)


# ----------------------------------------------------------------------------------- the noise schedule
@pytest.mark.parametrize("K", [2, 5, 10])
def test_vp_schedule_turns_any_action_into_noise_within_K_steps(K):
    """alpha_bar_K = exp(-(0.1 + 10) / 2) = 0.0064 for every K: a^K carries < 1 % of the clean action's
    signal power, so the chain really starts from noise (a linear 1e-4..2e-2 DDPM schedule would leave
    alpha_bar_5 = 0.95)."""
    s = diffsac.vp_schedule(K)
    assert s["alpha_bars"][-1] < 0.01
    assert math.isclose(s["alpha_bars"][-1].item(), math.exp(-5.05), rel_tol=1e-4)
    assert torch.all(s["alpha_bars"][1:] < s["alpha_bars"][:-1]) and torch.all(s["betas"] > 0) and torch.all(s["betas"] < 1)
    # the DDPM posterior of the last step (k = 1) is a^0 itself: coefficient 1 on a0_hat, variance 0
    assert math.isclose(s["coef_x0"][0].item(), 1.0, rel_tol=1e-5) and s["coef_xk"][0].abs() < 1e-6
    assert s["posterior_var"][0] == 0.0


# ----------------------------------------------------------------------------------- the chain log-likelihood
@pytest.mark.parametrize("K", [2, 5])
def test_chain_log_prob_is_the_sum_of_per_step_gaussian_log_densities_plus_the_tanh_correction(K):
    """Recomputed by hand, independently of the agent's code: the schedule in float64, every step's
    posterior mean from the network's eps prediction, torch.distributions for each Gaussian, and
    torch's Tanh + Affine transform for the squash's Jacobian on the last step."""
    actor = tiny_actor(K)
    obs = torch.randn(7, OBS) * 2
    torch.manual_seed(1)
    action, log_prob, trace = actor.sample(obs, trace=True)
    assert action.shape == (7, ACT) and log_prob.shape == (7,) and len(trace["x"]) == K + 1

    k_ = np.arange(1, K + 1)
    alphas = np.exp(-0.1 / K - 0.5 * (10.0 - 0.1) * (2 * k_ - 1) / K**2)
    abar = np.cumprod(alphas)
    abar_prev = np.concatenate([[1.0], abar[:-1]])
    hand, gaussian_only = torch.zeros(7, dtype=torch.float64), torch.zeros(7, dtype=torch.float64)
    for j, k in enumerate(range(K, 0, -1)):
        x_k, x_next = trace["x"][j], trace["x"][j + 1]
        with torch.no_grad():
            eps, raw = actor.network(x_k, k, obs)
        i = k - 1
        x0 = ((x_k.double() - math.sqrt(1 - abar[i]) * eps.double()) / math.sqrt(abar[i])).clamp(-3, 3)
        mean = ((1 - alphas[i]) * math.sqrt(abar_prev[i]) / (1 - abar[i])) * x0 \
            + ((1 - abar_prev[i]) * math.sqrt(alphas[i]) / (1 - abar[i])) * x_k.double()  # fmt: skip
        std = torch.exp(math.log(0.1) + (0.0 - math.log(0.1)) * torch.sigmoid(raw.double()))
        torch.testing.assert_close(trace["mean"][j].double(), mean, rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(trace["std"][j].double(), std, rtol=1e-5, atol=1e-6)
        step = D.Normal(mean, std).log_prob(x_next.double()).sum(-1)
        hand, gaussian_only = hand + step, gaussian_only + step
    u = trace["x"][-1].double()
    hand = hand - torch.log(torch.as_tensor(SCALE, dtype=torch.float64) * (1 - torch.tanh(u) ** 2) + 1e-6).sum(-1)
    torch.testing.assert_close(log_prob.double(), hand, rtol=1e-4, atol=1e-4)
    # the correction is there and matters: without it the value is the Gaussian path's
    assert (log_prob.double() - gaussian_only).abs().min() > 1e-2
    # the last step + squash is exactly torch's transformed density of the executed action
    last = D.TransformedDistribution(D.Normal(trace["mean"][-1].double(), trace["std"][-1].double()),
                                     [D.TanhTransform(), D.AffineTransform(torch.as_tensor(BIAS).double(),
                                                                           torch.as_tensor(SCALE).double())])  # fmt: skip
    last_step = D.Normal(trace["mean"][-1].double(), trace["std"][-1].double()).log_prob(u).sum(-1)
    ours_last = last_step - torch.log(torch.as_tensor(SCALE).double() * (1 - torch.tanh(u) ** 2) + 1e-6).sum(-1)
    keep = u.abs().max(-1).values < 2.5  # away from the float saturation of atanh
    torch.testing.assert_close(ours_last[keep], last.log_prob(action.double())[keep].sum(-1), rtol=1e-3, atol=1e-3)
    # the executed action is squashed into the box, never clamped
    torch.testing.assert_close(action, torch.tanh(trace["x"][-1]) * torch.as_tensor(SCALE) + torch.as_tensor(BIAS))
    # the estimator the losses use is the per-step average
    torch.manual_seed(1)
    _, log_pi = actor.get_action(obs)
    torch.testing.assert_close(log_pi[:, 0], log_prob / K)


def test_the_entropy_term_has_a_gradient_only_because_the_std_is_learned():
    """Why the std is learned. With reparameterised steps a^(k-1) = mu + sigma z, each step's
    log-density at the sample is -z^2/2 - log sigma - log(2 pi)/2: with a FIXED sigma (the DDPM
    posterior std) the chain's Gaussian log-likelihood is a constant of the weights, so the entropy
    term of the actor loss has zero gradient (only the tanh Jacobian, which merely rewards
    unsaturated actions, would be left) and an auto-tuned temperature drifts. With a learned,
    state-conditioned sigma_theta(a^k, k, s) it has a gradient, through log sigma at every step and
    through a^k into the later steps."""
    obs = torch.randn(16, OBS)

    def gaussian_part(actor):
        """sum_k log N(a^(k-1); mu_k, sigma_k^2) at the sampled path, (B,), without the squash's term."""
        torch.manual_seed(3)
        _, log_prob, trace = actor.sample(obs, trace=True)
        steps = [D.Normal(m, s).log_prob(x).sum(-1) for m, s, x in zip(trace["mean"], trace["std"], trace["x"][1:])]
        part = torch.stack(steps).sum(0)
        torch.testing.assert_close(log_prob, part - diffsac.tanh_log_det(trace["x"][-1], actor.action_scale))
        return part

    learned = tiny_actor(learn_std=True)
    part = gaussian_part(learned).mean()
    grads = torch.autograd.grad(part, list(learned.parameters()), allow_unused=True)
    named = {n: g for (n, _), g in zip(learned.named_parameters(), grads)}
    assert named["log_std_head.weight"] is not None and named["log_std_head.weight"].abs().sum() > 1e-4
    assert named["mid.0.weight"].abs().sum() > 1e-4  # the shared trunk, through every step's std
    assert named["eps_head.weight"] is not None and named["eps_head.weight"].abs().sum() > 1e-6  # via a^k -> later stds

    fixed = tiny_actor(learn_std=False)
    part = gaussian_part(fixed).mean()
    grads = torch.autograd.grad(part, list(fixed.parameters()), allow_unused=True)
    assert all(g is None or g.abs().max() < 1e-6 for g in grads)  # (x - mu) / sigma = z: mu's gradient cancels
    # while the full objective still trains the fixed chain's mean through Q (and the Jacobian)
    torch.manual_seed(3)
    action, log_prob, _ = fixed.sample(obs)
    (action.sum() + log_prob.sum()).backward()
    assert fixed.eps_head.weight.grad.abs().sum() > 0


def test_every_std_that_enters_a_log_prob_is_floored():
    """Whatever the network outputs, every step's std is in [min_std, 1] (the last DDPM step has zero
    posterior variance: unfloored, its log-density would diverge), and the chain log-prob stays finite."""
    obs = torch.randn(32, OBS) * 10
    for bias in (-1e4, 0.0, 1e4):
        actor = tiny_actor()
        with torch.no_grad():
            actor.log_std_head.weight.zero_(), actor.log_std_head.bias.fill_(bias)
        _, log_prob, trace = actor.sample(obs, trace=True)
        stds = torch.stack(trace["std"])
        assert stds.min() >= 0.1 - 1e-7 and stds.max() <= 1.0 + 1e-6 and torch.isfinite(log_prob).all()
        if bias < 0:
            torch.testing.assert_close(stds, torch.full_like(stds, 0.1))
    fixed = tiny_actor(learn_std=False)
    _, log_prob, trace = fixed.sample(obs, trace=True)
    assert torch.stack(trace["std"]).min() >= 0.1 - 1e-7 and torch.isfinite(log_prob).all()
    assert trace["std"][-1].max().item() == pytest.approx(0.1)  # k = 1: posterior std 0, floored
    # the Gaussian switch: CleanRL's log-std bound [-5, 2]
    g = diffsac.GaussianActor(OBS, ACT, SCALE, BIAS, 16)
    with torch.no_grad():
        g.fc_logstd.weight.zero_(), g.fc_logstd.bias.fill_(-1e4)
    assert torch.all(g(obs)[1] == -5.0)
    with torch.no_grad():
        g.fc_logstd.bias.fill_(1e4)
    assert torch.all(g(obs)[1] == 2.0)
    # the agent builds the learned-std chain (the fixed one is the tests' ablation only)
    built = diffsac.make_actor(diffsac.Args(policy="diffusion"), OBS, ACT, SCALE, BIAS)
    assert isinstance(built, diffsac.DiffusionActor) and built.learn_std


def test_the_target_entropy_is_reachable_above_the_std_floor():
    """A step whose std sits at the floor has entropy log(2 pi e) / 2 + log min_std per action dimension
    (checked here by Monte Carlo on the chain's own per-step estimate). The default floor keeps the
    target -|A| above that minimum, so the temperature can settle; DPPO's 0.1 would not (-0.88 > -1):
    the auto-tuned temperature would only ever fall, as the 0.1 run in the README shows."""
    default = diffsac.Args().min_std
    assert diffsac.floor_entropy_per_dim(default) < -1.0 - 0.25 < -1.0 < diffsac.floor_entropy_per_dim(0.1)
    for min_std in (default, 0.1):
        actor = tiny_actor(K=5, min_std=min_std)
        with torch.no_grad():
            actor.log_std_head.weight.zero_(), actor.log_std_head.bias.fill_(-1e4)  # every std at the floor
        torch.manual_seed(0)
        _, log_prob, trace = actor.sample(torch.randn(20_000, OBS), trace=True)
        gaussian = log_prob + diffsac.tanh_log_det(trace["x"][-1], actor.action_scale)  # the K steps' sum
        per_dim = -(gaussian / actor.K).mean().item() / ACT
        assert per_dim == pytest.approx(diffsac.floor_entropy_per_dim(min_std), abs=0.01)


def test_gaussian_switch_is_cleanrls_tanh_gaussian():
    torch.manual_seed(0)
    actor = diffsac.GaussianActor(OBS, ACT, SCALE, BIAS, 16)
    obs = torch.randn(64, OBS)
    mean, log_std = actor(obs)
    torch.manual_seed(5)
    action, log_pi = actor.get_action(obs)
    torch.manual_seed(5)
    u = mean + log_std.exp() * torch.randn_like(mean)  # the same noise
    ref = D.Normal(mean, log_std.exp()).log_prob(u) - torch.log(torch.as_tensor(SCALE) * (1 - torch.tanh(u) ** 2) + 1e-6)
    torch.testing.assert_close(log_pi[:, 0], ref.sum(-1))
    torch.testing.assert_close(action, torch.tanh(u) * torch.as_tensor(SCALE) + torch.as_tensor(BIAS))
    torch.testing.assert_close(actor.deterministic_action(obs), torch.tanh(mean) * torch.as_tensor(SCALE) + torch.as_tensor(BIAS))


def test_diffusion_actor_follows_diffusion_ql_and_its_deterministic_path_is_noise_free():
    actor = tiny_actor(K=5)
    emb = actor.time_mlp
    assert [m.out_features for m in emb if isinstance(m, torch.nn.Linear)] == [32, 16] and emb[0].dim == 16
    layers = list(actor.mid)
    assert sum(isinstance(m, torch.nn.Linear) for m in layers) == 3 and sum(isinstance(m, torch.nn.Mish) for m in layers) == 3
    obs = torch.randn(4, OBS)
    a1, a2 = actor.deterministic_action(obs), actor.deterministic_action(obs)
    torch.testing.assert_close(a1, a2)
    lo, hi = torch.as_tensor(BIAS - SCALE), torch.as_tensor(BIAS + SCALE)
    sampled, _ = actor.get_action(obs.repeat(50, 1))
    assert (sampled >= lo).all() and (sampled <= hi).all() and sampled.std(0).min() > 1e-3  # stochastic


# ----------------------------------------------------------------------------------- the boundary rule
class Counter(gym.Env):
    """obs = [episode id, t]; ends at t = 3, by termination (terminate=True) or by truncation."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

    def __init__(self, terminate: bool):
        self.terminate, self.episode = terminate, -1

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.episode, self.t = self.episode + 1, 0
        return np.array([self.episode, 0], np.float32), {}

    def step(self, action):
        self.t += 1
        end = self.t == 3
        return np.array([self.episode, self.t], np.float32), -1.0, end and self.terminate, end and not self.terminate, {}


def test_buffer_skips_the_reset_step_and_stores_termination_but_not_truncation():
    """Through a real gymnasium 1.x vector env (NEXT_STEP autoreset): every stored transition is a
    within-episode step t -> t + 1; a termination is stored as terminated (no bootstrap), a
    truncation as not terminated (it bootstraps)."""
    envs = gym.vector.SyncVectorEnv([lambda: Counter(True), lambda: Counter(False)],
                                    autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)  # fmt: skip
    rb = diffsac.ReplayBuffer(100, 2, 1, "cpu")
    obs, _ = envs.reset(seed=0)
    prev_done = np.zeros(2, bool)
    for _ in range(16):  # 4 episodes of 3 steps + 1 reset step each, per env
        actions = np.zeros((2, 1), np.float32)
        next_obs, rewards, terminations, truncations, _ = envs.step(actions)
        diffsac.store_transitions(rb, obs, next_obs, actions, rewards, terminations, prev_done)
        prev_done = terminations | truncations
        obs = next_obs
    envs.close()
    o, n = rb.obs[: len(rb)], rb.next_obs[: len(rb)]
    assert len(rb) == 2 * 4 * 3  # per env: 16 steps = 4 x (3 real + 1 reset step)
    assert np.all(n[:, 0] == o[:, 0]) and np.all(n[:, 1] == o[:, 1] + 1)  # never across an episode
    at_end = n[:, 1] == 3
    # env 0 terminates (even rows' episodes), env 1 truncates: only terminations stop bootstrapping
    assert rb.terminations[: len(rb)][at_end].sum() == 4 and at_end.sum() == 8
    assert np.all(rb.terminations[: len(rb)][~at_end] == 0)


@pytest.mark.slow
@pytest.mark.parametrize("policy", ["diffusion", "gaussian"])
def test_temperature_loss_is_cleanrls_on_alpha_with_target_minus_a(policy, tmp_path, monkeypatch):
    """Inside train(): alpha_loss = -alpha (log pi + target) with alpha itself (not log alpha) at its
    value before the step and the target -|A| (-1 on InvertedPendulum), log pi the estimator whose
    negative mean the run logs as entropy."""
    monkeypatch.chdir(tmp_path)
    records = diffsac.train(small_args(policy=policy, total_timesteps=160, policy_frequency=1))["losses"]
    actor = [r for r in records if "alpha_loss" in r]
    assert len(actor) >= 30
    for before, now in zip(actor, actor[1:]):
        expected = -before["alpha"] * (-now["entropy"] - 1.0)
        # float32: log pi + target cancels to ~0.5 % of log pi, so ~1e-5 relative rounding is expected
        assert now["alpha_loss"] == pytest.approx(expected, rel=1e-3, abs=1e-6)
    assert len({r["alpha"] for r in actor}) > 10  # the temperature is tuned


# ----------------------------------------------------------------------------------- end to end
@pytest.mark.slow
@pytest.mark.parametrize("policy", ["diffusion", "gaussian"])
def test_trains_saves_resumes_reloads_and_evaluates(policy, tmp_path, monkeypatch):
    """A run with a checkpoint at step 200; a second run resumed from that checkpoint continues with
    exactly the losses the uninterrupted run had; the saved model reloads and evaluates."""
    monkeypatch.chdir(tmp_path)
    full = diffsac.train(small_args(policy=policy, checkpoint_every=200, save_model=True, eval_every=150))
    run_dir = Path(full["run_dir"])
    assert (run_dir / "diffsac.cleanrl_model").is_file() and (run_dir / "checkpoint.pt").is_file()
    assert any(p.name.startswith("events.out.tfevents") for p in run_dir.iterdir())
    losses = full["losses"]
    assert len(losses) >= 150 and all(math.isfinite(r["qf_loss"]) for r in losses)
    assert sum("actor_loss" in r for r in losses) >= 50 and all(math.isfinite(r["alpha"]) for r in losses if "alpha" in r)
    assert [step for step, _ in full["eval"]] == [150, 300] and all(len(r) == 2 for _, r in full["eval"])
    checkpoint = tmp_path / "checkpoint_200.pt"
    shutil.copy(run_dir / "checkpoint.pt", checkpoint)
    resumed = diffsac.train(small_args(policy=policy, resume=str(checkpoint)))
    at = torch.load(checkpoint, weights_only=False)["num_updates"]
    after = [r for r in losses if r["update"] > at]
    assert len(after) >= 50 and resumed["losses"] == after
    # reload with a different architecture on the command line: the saved one is used
    other = "gaussian" if policy == "diffusion" else "diffusion"
    evaluated = diffsac.train(small_args(policy=other, load_model=str(run_dir / "diffsac.cleanrl_model"), eval_only=True,
                                         eval_episodes=3))  # fmt: skip
    (_, returns), = evaluated["eval"]
    # the saved architecture's policy: its first two episodes are the training run's last evaluation
    assert len(returns) == 3 and returns[:2] == full["eval"][-1][1]
    # the deterministic evaluation is reproducible: the final evaluation of the training run
    again = diffsac.train(small_args(load_model=str(run_dir / "diffsac.cleanrl_model"), eval_only=True))
    assert again["eval"][0][1] == full["eval"][-1][1]


@pytest.mark.slow
@pytest.mark.parametrize("policy", ["diffusion", "gaussian"])
def test_same_seed_gives_identical_first_losses(policy, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = small_args(policy=policy, total_timesteps=160)
    first, second = diffsac.train(args)["losses"], diffsac.train(args)["losses"]
    assert len(first) >= 50 and first == second
    other = diffsac.train(dataclasses.replace(args, seed=2))["losses"]
    assert other[0]["qf_loss"] != first[0]["qf_loss"]


def test_args_have_cleanrls_names_and_defaults():
    fields = {f.name for f in dataclasses.fields(diffsac.Args)}
    required = ("exp_name seed torch_deterministic cuda track wandb_project_name wandb_entity capture_video env_id "
                "total_timesteps num_envs buffer_size gamma tau batch_size learning_starts policy_lr q_lr "
                "policy_frequency target_network_frequency autotune alpha policy diffusion_steps eval_every "
                "eval_episodes save_model checkpoint_every resume load_model eval_only").split()  # fmt: skip
    assert set(required) <= fields
    a = diffsac.Args()
    assert (a.env_id, a.total_timesteps, a.buffer_size, a.gamma, a.tau, a.batch_size, a.learning_starts, a.policy_lr,
            a.q_lr, a.policy_frequency, a.target_network_frequency, a.alpha, a.autotune) == (
        "Hopper-v5", 1_000_000, 1_000_000, 0.99, 0.005, 256, 5_000, 3e-4, 1e-3, 2, 1, 0.2, True)  # fmt: skip
    assert (a.policy, a.diffusion_steps, a.min_std) == ("diffusion", 5, 0.05)


def test_resume_refuses_a_ring_of_another_size():
    """pos and full index a ring of the saved size: another size would replay the wrong transitions."""
    rb = diffsac.ReplayBuffer(10, 3, 1, "cpu")
    rb.add(np.ones(3), np.ones(3), np.ones(1), 1.0, False)
    diffsac.ReplayBuffer(10, 3, 1, "cpu").load_state_dict(rb.state_dict())
    with pytest.raises(ValueError, match="--buffer-size"):
        diffsac.ReplayBuffer(5, 3, 1, "cpu").load_state_dict(rb.state_dict())
