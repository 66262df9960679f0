# Diff-HySAC, the hybrid soft actor-critic with a diffusion motion policy of Diff-HySAC (Le et al.,
# RA-L 2025, section 2.2) on the nonprehensile-gym pose-alignment tasks. A single-file reference in
# the style of CleanRL's sac_continuous_action.py, derived line by line from agents/hysac.py, so that
# `diff agents/hysac.py agents/diff_hysac.py` shows exactly what the diffusion policy changes.
# What is not the algorithm (point-cloud backbone, replay buffer, evaluation, checkpoints,
# progress) is the installed library nonprehensile_rl, as CleanRL's agents import cleanrl_utils.
"""Diff-HySAC: a location policy over the object points and a K-step diffusion motion policy per point.

The action is hybrid: a contact ``location`` (the index of one of the N observed object points)
and a ``motion`` (3,) in [-1, 1]. The actor maps every object point i to a location logit and a
feature f_i on which a reverse diffusion chain a^K -> ... -> a^0 is conditioned (pre-tanh space);
each step is a reparameterised Gaussian p_theta(a^(k-1) | a^k, k, f_i) with a LEARNED,
state-conditioned std, floored, and the motion is tanh(a^0). The critic maps every point to
Q(s, i, a_i). The objective carries the joint entropy of HySAC with the motion entropy estimated
from the chain: by default the last denoising step's log-density (tanh Jacobian included), which
bounds the executed motion's entropy; ``--motion-entropy path`` is the paper's path log-likelihood
(section 2.1, per-step average). Two temperatures auto-tuned to targets on that scale;
expectations over points in closed form.
Evaluation takes the most probable location and the noise-free chain. Run
``python agents/diff_hysac.py --help`` for the arguments; ``--preset cpu`` gives the CPU setting.

Why the std is learned: with a FIXED per-step std and reparameterised sampling a^(k-1) = mu + sigma z,
each step's log-density at the sample is -z^2/2 - log sigma - const, independent of the weights: the
entropy term would give the chain no gradient (tests/test_agents_diffusion.py shows both cases).
"""

from __future__ import annotations

import copy
import os
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from nonprehensile_rl.blocks import Linear, Mish, SinusoidalPosEmb
from nonprehensile_rl.cli import RunArgs, main
from nonprehensile_rl.envs import to_tensor
from nonprehensile_rl.pointnet import Backbone, Head, cloud_geometry
from nonprehensile_rl.run import Run


@dataclass
class Args(RunArgs):
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment"""

    # Algorithm specific arguments
    gamma: float = 0.99
    """the discount factor gamma"""
    tau: float = 0.005
    """target smoothing coefficient"""
    policy_lr: float = 1e-4
    """the learning rate of the policy network optimizer"""
    q_lr: float = 1e-4
    """the learning rate of the Q network optimizer"""
    policy_frequency: int = 1
    """the frequency of training the policy (delayed), in critic updates"""
    target_network_frequency: int = 1
    """the frequency of updates for the target networks, in critic updates"""
    alpha_loc: float = 0.01
    """initial (or, without autotune, fixed) temperature of the location entropy"""
    alpha_m: float = 0.01
    """initial (or, without autotune, fixed) temperature of the motion entropy"""
    autotune: bool = True
    """automatic tuning of both entropy temperatures"""
    alpha_lr: float = 1e-3
    """the learning rate of the temperatures (log alpha moves ~alpha_lr per update)"""
    target_entropy_loc_scale: float = 0.4
    """target location entropy = scale * log N (a scale of 0.89 would keep the location nearly uniform for N = 400)"""
    target_entropy_m: float = -3.0
    """target entropy of the motion policy at a point, -|A|, on the scale of the estimate (last_step: the last step's log-density; path: the chain log-likelihood / K)"""
    diffusion_steps: int = 5
    """K, the number of denoising steps of the motion chain (Diffusion-QL and QSM use 5 with the VP schedule)"""
    min_std: float = 0.05
    """floor of every std that enters a log-prob; below 0.089, so that the target entropy -|A| stays reachable (docs/agents.md)"""
    actor_grad_clip: float = 1.0
    """max gradient norm of the actor (Diffusion-QL): K chained steps amplify gradients (0: no clip)"""
    motion_entropy: Literal["path", "last_step"] = "last_step"
    """the motion entropy estimate: last_step (the last denoising step's log-density with the tanh Jacobian) or path (the paper's: the chain's log-likelihood / K); docs/agents.md compares them"""


# ----------------------------------------------------------------------------------- networks
class Actor(nn.Module):
    """Actor map: for every object point i a location logit and the feature f_i that conditions the
    point's diffusion motion policy. forward -> logits (B, N), feature (B, N, F); the motion is
    ``sample_motion(actor.motion, feature)`` (the chain runs on any rows of the feature)."""

    def __init__(self, net: str, num_object: int, diffusion_steps: int = 5, min_std: float = 0.05):
        super().__init__()
        self.backbone = Backbone(net, num_object)
        self.motion = DiffusionMotion(
            self.backbone.feature_dim, DIFFUSION_WIDTHS[net], diffusion_steps, min_std
        )
        self.location = Head(self.backbone.feature_dim, 1)

    def forward(self, points, flow, geo=None):
        feature = self.backbone(points, flow, geo)
        return self.location(feature).squeeze(-1), feature


# ----------------------------------------------------------------------------------- the diffusion motion policy
VP_BETA_MIN, VP_BETA_MAX = 0.1, 10.0
X0_CLIP = 3.0  # pre-tanh units: tanh(3) = 0.995 (a [-1, 1] clip here would cap |motion| at tanh(1) = 0.76)
DIFF_LOG_STD_MAX = 0.0  # a denoising step is never noisier than the N(0, I) prior
# the noise predictor's Mish MLP per network preset (paper: Diffusion-QL's 3 x 256; tiny: the width of
# HySAC's motion head, so that one denoising step costs what HySAC's whole motion head does)
DIFFUSION_WIDTHS = {"paper": (256, 256, 256), "small": (128, 128, 128), "tiny": (128, 128)}


def vp_schedule(
    K: int, beta_min: float = VP_BETA_MIN, beta_max: float = VP_BETA_MAX
) -> dict[str, torch.Tensor]:
    """The discretised variance-preserving SDE schedule (Song et al. 2021; Diffusion-QL's
    vp_beta_schedule) for K steps, every tensor (K,) float32 indexed k-1 for step k = 1..K:
      alpha_k = exp(-beta_min / K - (beta_max - beta_min) (2k - 1) / (2 K^2)),   beta_k = 1 - alpha_k,
      alpha_bar_k = prod_{j<=k} alpha_j = exp(-beta_min k / K - (beta_max - beta_min) k^2 / (2 K^2)),
    so alpha_bar_K = exp(-(beta_min + beta_max) / 2) = 0.0064 whatever K: a^K is noise for any K
    (the linear DDPM 1e-4..2e-2 schedule leaves alpha_bar_5 = 0.95: the chain would barely denoise).
    Also the DDPM posterior q(a^(k-1) | a^k, a^0) (Ho et al. 2020, Eq. 7):
      mean = coef_x0_k a^0 + coef_xk_k a^k, variance = beta_k (1 - alpha_bar_(k-1)) / (1 - alpha_bar_k)."""
    k = torch.arange(1, K + 1, dtype=torch.float64)
    alphas = torch.exp(-beta_min / K - 0.5 * (beta_max - beta_min) * (2 * k - 1) / K**2)
    betas = 1 - alphas
    alpha_bars = torch.cumprod(alphas, 0)
    alpha_bars_prev = torch.cat([torch.ones(1, dtype=torch.float64), alpha_bars[:-1]])
    schedule = {
        "alpha_bars": alpha_bars,
        "coef_x0": betas * alpha_bars_prev.sqrt() / (1 - alpha_bars),
        "coef_xk": (1 - alpha_bars_prev) * alphas.sqrt() / (1 - alpha_bars),
        "posterior_var": betas * (1 - alpha_bars_prev) / (1 - alpha_bars),
    }
    return {name: t.float() for name, t in schedule.items()}


class DiffusionMotion(nn.Module):
    """The per-point diffusion motion policy: a K-step reverse chain in pre-tanh space conditioned
    on a point's actor feature f (..., F); the motion is tanh(a^0).

    Noise predictor as Diffusion-QL (Wang et al. 2023): step embedding 16 -> 32 -> 16 (sinusoidal,
    Mish), then [a^k, emb(k), f] -> Mish MLP (``widths``) -> eps_theta (3) and the raw log-std (3) of
    the step; the first layer is split by input (its f part is computed once per chain, not K times:
    the same function as one Linear on the concatenation). Each step k = K..1 (paper section 2.1: the
    reparameterisation a^(k-1) = f_theta(eps; a^k, k, s)):
      a0_hat  = clip((a^k - sqrt(1 - alpha_bar_k) eps_theta) / sqrt(alpha_bar_k), +-X0_CLIP)   (DDPM Eq. 15;
                unclipped at k = 1, whose mean is the motion's: tanh bounds it, a clip would leave a dead zone)
      mu      = coef_x0_k a0_hat + coef_xk_k a^k                                              (DDPM Eq. 7)
      sigma   = exp(log min_std + (DIFF_LOG_STD_MAX - log min_std) sigmoid(raw))  in [min_std, 1]
      a^(k-1) = mu + sigma z,  z ~ N(0, I)
    sigma is learned and state-conditioned so that the chain log-likelihood has a gradient, and
    bounded smoothly: never below the floor (the last DDPM step has zero posterior variance: its
    log-density would diverge) and with a gradient near it (a hard clamp would cut it).
    learn_std=False: the fixed-std chain (the DDPM posterior std, floored) that the tests use to
    show why the std must be learned.
    """

    def __init__(
        self, feature_dim: int, widths: tuple[int, ...], K: int, min_std: float, learn_std: bool = True
    ):
        super().__init__()
        self.K, self.min_std, self.learn_std = K, min_std, learn_std
        self.time_mlp = nn.Sequential(SinusoidalPosEmb(16), Linear(16, 32), Mish(), Linear(32, 16))
        self.cond = Linear(feature_dim, widths[0])  # the f part of the first layer (with its bias)
        self.inp_x = Linear(3, widths[0], bias=False)  # the a^k part
        self.inp_t = Linear(16, widths[0], bias=False)  # the emb(k) part
        layers: list[nn.Module] = [Mish()]
        for i in range(len(widths) - 1):
            layers += [Linear(widths[i], widths[i + 1]), Mish()]
        self.mid = nn.Sequential(*layers)
        self.out = Linear(widths[-1], 6)
        for name, t in vp_schedule(K).items():
            self.register_buffer(name, t)

    def network(self, x, k: int, cond) -> tuple[torch.Tensor, torch.Tensor]:
        """eps_theta and the raw (unbounded) log-std (..., 3) float32 at a^k = x (..., 3), step k in
        1..K, cond = self.cond(f) (..., W)."""
        emb = self.time_mlp(torch.full((1,), float(k), device=x.device))  # (1, 16): one per step
        h = self.mid(cond + self.inp_x(x) + self.inp_t(emb))
        with torch.autocast(h.device.type, enabled=False):  # the outputs in float32 (as `head`)
            eps, raw_log_std = self.out(h.float()).chunk(2, -1)
        return eps, raw_log_std

    def step_distribution(self, x, k: int, cond) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and std (..., 3) float32 of p_theta(a^(k-1) | a^k = x, k, f) with x (..., 3) and
        cond = self.cond(f) (..., W); every std is >= min_std."""
        eps, raw_log_std = self.network(x, k, cond)
        i = k - 1
        x0 = (x - (1 - self.alpha_bars[i]).sqrt() * eps) / self.alpha_bars[i].sqrt()  # DDPM Eq. 15
        if k > 1:
            # Diffusion-QL's clip of x0_hat keeps the intermediate steps bounded; not at k = 1, where
            # the mean IS x0_hat (coef_xk_1 = 0): a clamped last mean has zero gradient past the clip
            # (a dead zone that neither Q nor the Jacobian term could leave); tanh bounds the motion
            x0 = x0.clamp(-X0_CLIP, X0_CLIP)
        mean = self.coef_x0[i] * x0 + self.coef_xk[i] * x  # DDPM Eq. 7, the posterior mean
        if self.learn_std:
            lo = float(np.log(self.min_std))
            std = torch.exp(lo + (DIFF_LOG_STD_MAX - lo) * torch.sigmoid(raw_log_std))
        else:  # the ablation: the DDPM posterior std (k = 1: zero), floored
            std = self.posterior_var[i].sqrt().clamp_min(self.min_std).expand_as(mean)
        return mean, std

    def chain(self, feature, deterministic: bool = False, trace: bool = False, estimator: str = "path"):
        """Run the chain a^K ~ N(0, I) -> a^0 at every row of feature (..., F).

        Returns the motion tanh(a^0) (..., 3), a log-likelihood (...,) and a trace (or None).
        estimator "path": the chain log-likelihood
          log pi(path) = sum_{k=1..K} log N(a^(k-1); mu_k, sigma_k^2) - sum_axes log(1 - tanh(a^0)^2 + 1e-6),
        the log-density of the sampled path (paper section 2.1, the entropy term of J_pi(theta); the
        prior log N(a^K; 0, I) has no parameters and is left out, k = 1..K as in the paper's
        gradient); "last_step": the last step's term alone, log N(a^0; mu_1, sigma_1^2) - the same
        Jacobian, whose expectation is -H(a^0 | a^1) - E[Jacobian] <= -H(tanh(a^0)): conditioning
        cannot raise an entropy, so it bounds the EXECUTED motion's entropy from below, while the
        path's per-step average also credits early-step noise that later steps wash out. Both with
        the tanh Jacobian of the squashing (the final action is never clamped). Gradients flow
        through every step. deterministic: a^K = 0 and z = 0 at every step (the noise-free chain;
        its log-likelihood is not meaningful). trace: the lists x [a^K .. a^0], mean, std and z."""
        if estimator not in ("path", "last_step"):
            raise ValueError(f"estimator: must be 'path' or 'last_step', got {estimator!r}")
        cond = self.cond(feature)
        x = torch.zeros(*feature.shape[:-1], 3, device=feature.device)
        if not deterministic:
            x = torch.randn_like(x)
        log_prob = torch.zeros(feature.shape[:-1], device=feature.device)
        record = {"x": [x], "mean": [], "std": [], "z": []} if trace else None
        for k in range(self.K, 0, -1):
            mean, std = self.step_distribution(x, k, cond)
            z = torch.zeros_like(mean) if deterministic else torch.randn_like(mean)
            x = mean + std * z  # reparameterised: a^(k-1) = f_theta(z; a^k, k, s)
            # log N(a^(k-1); mu, sigma^2) at the sample, written with z = (a^(k-1) - mu) / sigma (exact):
            # with a fixed sigma this term would not depend on theta at all
            step_log_prob = (-0.5 * z**2 - std.log() - 0.5 * np.log(2 * np.pi)).sum(-1)
            log_prob = log_prob + step_log_prob if estimator == "path" or k == 1 else log_prob
            if trace:
                for key, value in (("x", x), ("mean", mean), ("std", std), ("z", z)):
                    record[key].append(value)
        log_prob = log_prob - torch.log(1 - torch.tanh(x) ** 2 + 1e-6).sum(-1)  # tanh with its Jacobian
        return torch.tanh(x), log_prob, record


def sample_motion(
    motion: DiffusionMotion, feature: torch.Tensor, estimator: str = "path"
) -> tuple[torch.Tensor, torch.Tensor]:
    """Reparameterised a ~ pi_m(. | s, i) by the chain at every row of feature (..., F); returns
    a (..., 3) and the log pi_m estimate (...,): "path", on the per-step scale, the chain
    log-likelihood / K, so that the target entropy -|A| keeps its meaning for any K (the paper's
    objective with alpha_m / K; the sum would need -K |A|); "last_step", the last step's
    log-density, already on the scale of one Gaussian (``DiffusionMotion.chain``)."""
    a, log_prob, _ = motion.chain(feature, estimator=estimator)
    return a, log_prob / motion.K if estimator == "path" else log_prob


class TwinCritic(nn.Module):
    """Twin critic maps on one critic backbone: Q_k(s, i, a_i) = MLP_k([feature_i, a_i])."""

    def __init__(self, net: str, num_object: int):
        super().__init__()
        self.backbone = Backbone(net, num_object)
        self.q1 = Head(self.backbone.feature_dim + 3, 1)
        self.q2 = Head(self.backbone.feature_dim + 3, 1)

    def heads(self, feature, motion):
        """feature (..., F), motion (..., 3) -> Q1, Q2 (...)."""
        h = torch.cat([feature, motion], -1)
        return self.q1(h).squeeze(-1), self.q2(h).squeeze(-1)


# ----------------------------------------------------------------------------------- the policy
@torch.no_grad()
def act(actor, points, flow, args: Args, deterministic: bool):
    """Sample the hybrid policy: location ~ pi_loc, motion ~ pi_m(. | s, location) by the chain;
    deterministic: the most probable location and the noise-free chain. Returns location (B,) int64
    and motion (B, 3) float32 numpy arrays. The critic is not needed: the location is the actor's."""
    with torch.autocast(points.device.type, dtype=torch.bfloat16, enabled=args.bf16):
        logits, feature = actor(points, flow, cloud_geometry(points, args.num_points, args.net))
        logits = logits.float()
        if deterministic:
            location = logits.argmax(-1)
        else:
            location = torch.multinomial(F.softmax(logits, -1), 1).squeeze(-1)
        rows = torch.arange(len(location), device=location.device)
        feature = feature[rows, location]  # (B, F): the chain runs at the chosen point only
        motion = actor.motion.chain(feature, deterministic)[0]
    return location.cpu().numpy(), motion.float().cpu().numpy().astype(np.float32)


# ----------------------------------------------------------------------------------- the update equations
def soft_target(
    reward, terminated, next_logits, min_qf_next, next_motion_log_prob, alpha_loc, alpha_m, gamma: float
) -> torch.Tensor:
    """Diff-HySAC's critic target (paper section 2.2, y_t with the chain's entropy term), (B,): reward,
    terminated (B,); at s', next_logits (B, N) of pi_loc, min_qf_next (B, N) = min(Q1', Q2')(s', i, a'_i)
    and next_motion_log_prob (B, N) = the motion's log-density estimate (``sample_motion``: the last
    step's, or with --motion-entropy path the chain log-likelihood / K) of a'_i ~ pi_m(. | s', i), sampled
    by the chain at EVERY point. The soft value, in closed form over the locations:
    V(s') = sum_i pi_loc(i|s') [Q'_i - alpha_loc log pi_loc(i|s') - alpha_m log pi_m(a'_i|s', i)];
    y = r + gamma (1 - terminated) V(s'). Not clamped (unlike HACMan): the entropy bonus can make
    a soft value positive."""
    log_pi = F.log_softmax(next_logits, -1)
    next_v = (log_pi.exp() * (min_qf_next - alpha_loc * log_pi - alpha_m * next_motion_log_prob)).sum(-1)
    return reward + gamma * (1.0 - terminated) * next_v


def hysac_actor_loss(logits, min_qf_pi, motion_log_prob, alpha_loc, alpha_m):
    """Diff-HySAC's actor loss (the paper's section 2.2 J_i, summed over the points with the location
    probabilities; alpha_1 = alpha_loc, alpha_2 = alpha_m):
    J = mean_batch sum_i pi_loc(i|s) [alpha_loc log pi_loc(i|s) + alpha_m log pi_m(a_i^0|s, i) - Q(s, i, a_i^0)],
    log pi_m the estimate of ``sample_motion``: the last step's log p_theta(a_i^0|a_i^1, 1, s) with the
    tanh Jacobian (the default), or with --motion-entropy path the paper's per-step average
    (1/K) sum_k log p_theta(a_i^(k-1)|a_i^k, k, s) (alpha_2 = alpha_m / K),
    logits, min_qf_pi, motion_log_prob (B, N) with a_i reparameterised through the whole chain. The
    location probabilities and the motions both receive gradients. Returns loss, log pi_loc (B, N)."""
    log_pi = F.log_softmax(logits, -1)
    return (log_pi.exp() * (alpha_loc * log_pi + alpha_m * motion_log_prob - min_qf_pi)).sum(
        -1
    ).mean(), log_pi


def temperature_losses(
    log_alpha_loc, log_alpha_m, log_pi, motion_log_prob, target_loc: float, target_m: float
):
    """The two temperature losses (CleanRL's, on alpha itself), log_pi and motion_log_prob (B, N):
    loss_loc = mean_b -alpha_loc (sum_i pi_i log pi_i + target_loc)         (location entropy vs its target)
    loss_m   = mean_b -alpha_m (sum_i pi_i log pi_m(a_i|s, i) + target_m)   (expected motion entropy vs -|A|;
               log pi_m the estimate of ``sample_motion``, on whose scale the target is)
    Each temperature rises while its entropy is below target and falls while above."""
    pi = log_pi.exp().detach()
    loc_log_prob = (pi * log_pi.detach()).sum(-1)  # -H(pi_loc), (B,)
    m_log_prob = (pi * motion_log_prob.detach()).sum(-1)  # -E_i H(pi_m(. | s, i)) (one-sample estimate)
    loss_loc = (-log_alpha_loc.exp() * (loc_log_prob + target_loc)).mean()
    loss_m = (-log_alpha_m.exp() * (m_log_prob + target_m)).mean()
    return loss_loc, loss_m


# ----------------------------------------------------------------------------------- training
def train(args: Args) -> dict:
    """Train (or, with --eval-only, evaluate). Returns {"losses": [...], "eval": [...], "run_dir": ...};
    losses: one dict per gradient update (the tests compare them between runs)."""
    run = Run(args)
    device, rng, amp, N = run.device, run.rng, run.amp, args.num_points
    actor = Actor(args.net, N, args.diffusion_steps, args.min_std).to(device)
    qf = TwinCritic(args.net, N).to(device)
    run.load_networks(actor=actor, qf=qf)
    qf_target = copy.deepcopy(qf)  # SAC has no target actor
    for p in qf_target.parameters():
        p.requires_grad_(False)
    q_optimizer = torch.optim.Adam(qf.parameters(), lr=args.q_lr, foreach=True)
    actor_optimizer = torch.optim.Adam(actor.parameters(), lr=args.policy_lr, foreach=True)

    # Automatic entropy tuning: one temperature per entropy term, each with its own target
    target_loc = args.target_entropy_loc_scale * float(np.log(N))
    log_alpha_loc = torch.tensor(float(np.log(args.alpha_loc)), device=device, requires_grad=True)
    log_alpha_m = torch.tensor(float(np.log(args.alpha_m)), device=device, requires_grad=True)
    a_optimizer = torch.optim.Adam([log_alpha_loc, log_alpha_m], lr=args.alpha_lr, foreach=True)
    run.banner(actor.backbone, f"K = {args.diffusion_steps} denoising steps")

    def policy(points, flow, rng):  # what evaluation runs: rng None the deterministic policy, else a sample
        return act(actor, points, flow, args, deterministic=rng is None)

    if args.eval_only:
        return run.evaluate_only(policy)
    run.start(
        policy,
        qf_target=qf_target,
        log_alpha_loc=log_alpha_loc,
        log_alpha_m=log_alpha_m,
        a_optimizer=a_optimizer,
        actor_optimizer=actor_optimizer,
        q_optimizer=q_optimizer,
    )

    while run.global_step < args.total_timesteps:
        # ALGO LOGIC: put action logic here
        if run.global_step < args.learning_starts:  # uniform warm-up: any object point, any motion
            location = rng.integers(0, N, args.num_envs)
            motion = rng.uniform(-1.0, 1.0, (args.num_envs, 3)).astype(np.float32)
        else:
            location, motion = act(actor, *to_tensor(run.obs, device), args, deterministic=False)

        # TRY NOT TO MODIFY: execute the game and log data.
        run.step(location, motion)

        # ALGO LOGIC: training.
        for update in run.updates():
            data = run.rb.sample(args.batch_size, rng)
            (points, flow), (next_points, next_flow) = data["obs"], data["next_obs"]
            geo, next_geo = cloud_geometry(points, N, args.net), cloud_geometry(next_points, N, args.net)
            alpha_loc, alpha_m = log_alpha_loc.exp().item(), log_alpha_m.exp().item()
            with torch.no_grad(), amp():
                next_logits, next_feature = actor(next_points, next_flow, next_geo)
                # a'_i ~ pi_m(. | s', i) by the K-step chain at every point: (B, N, 3), log-prob estimates (B, N)
                next_motion, next_motion_log_prob = sample_motion(actor.motion, next_feature, args.motion_entropy)
                # Q'_i = min(Q1', Q2')(s', i, a'_i) on the target critic maps, (B, N)
                qf1_next, qf2_next = qf_target.heads(
                    qf_target.backbone(next_points, next_flow, next_geo), next_motion
                )
                next_q_value = soft_target(
                    data["reward"],
                    data["terminated"],
                    next_logits,
                    torch.min(qf1_next, qf2_next),
                    next_motion_log_prob,
                    alpha_loc,
                    alpha_m,
                    args.gamma,
                )

            # Q_k(s, a) at the stored location and motion; the critic loss is SAC's
            with amp():
                feature = qf.backbone(points, flow, geo, rows=data["location"][:, None])[:, 0]  # (B, F)
                qf1_a_values, qf2_a_values = qf.heads(feature, data["motion"])
            qf1_loss = F.mse_loss(qf1_a_values, next_q_value)
            qf2_loss = F.mse_loss(qf2_a_values, next_q_value)
            qf_loss = qf1_loss + qf2_loss
            q_optimizer.zero_grad()
            qf_loss.backward()
            q_optimizer.step()
            record = {
                "update": update,
                "global_step": run.global_step,
                "qf_loss": qf_loss.item(),
                "qf1_values": qf1_a_values.mean().item(),
            }

            if update % args.policy_frequency == 0:
                with torch.no_grad(), amp():  # the critic backbone does not depend on the actor
                    q_feature = qf.backbone(points, flow, geo)
                with amp():
                    logits, feature = actor(points, flow, geo)
                    # reparameterised a_i ~ pi_m(. | s, i) through the whole chain at every point
                    motion_pi, motion_log_prob = sample_motion(actor.motion, feature, args.motion_entropy)
                    qf1_pi, qf2_pi = qf.heads(q_feature, motion_pi)  # (B, N)
                actor_loss, log_pi = hysac_actor_loss(
                    logits, torch.min(qf1_pi, qf2_pi), motion_log_prob, alpha_loc, alpha_m
                )
                actor_optimizer.zero_grad()
                # paper section 2.1's gradient: -dQ/da^0 da^0/dtheta + sum_k d log p_theta(a^(k-1)|a^k, k, s)/dtheta
                actor_loss.backward(inputs=list(actor.parameters()))  # not into the critic's weights
                if args.actor_grad_clip > 0:  # K chained steps amplify gradients (Diffusion-QL clips)
                    record["actor_grad_norm"] = nn.utils.clip_grad_norm_(
                        actor.parameters(), args.actor_grad_clip
                    ).item()
                actor_optimizer.step()
                record["actor_loss"] = actor_loss.item()
                if args.autotune:
                    alpha_loc_loss, alpha_m_loss = temperature_losses(
                        log_alpha_loc,
                        log_alpha_m,
                        log_pi,
                        motion_log_prob,
                        target_loc,
                        args.target_entropy_m,
                    )
                    a_optimizer.zero_grad()
                    (alpha_loc_loss + alpha_m_loss).backward()
                    a_optimizer.step()
                    record["alpha_loc_loss"], record["alpha_m_loss"] = (
                        alpha_loc_loss.item(),
                        alpha_m_loss.item(),
                    )
                pi = log_pi.exp().detach()
                record["location_entropy"] = -(pi * log_pi.detach()).sum(-1).mean().item()
                record["motion_entropy"] = -(pi * motion_log_prob.detach()).sum(-1).mean().item()
                record["alpha_loc"], record["alpha_m"] = alpha_loc, alpha_m

            if update % args.target_network_frequency == 0:  # Polyak averaging
                with torch.no_grad():  # theta' <- (1 - tau) theta' + tau theta, all tensors in one call each
                    targets = list(qf_target.parameters())
                    torch._foreach_mul_(targets, 1 - args.tau)
                    torch._foreach_add_(targets, torch._foreach_mul(list(qf.parameters()), args.tau))
            run.log(record)

        run.end_step()  # charts, evaluation, checkpoint

    return run.finish()


if __name__ == "__main__":
    main(train, Args)
