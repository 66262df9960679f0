# Con-HySAC, the hybrid soft actor-critic with a consistency motion policy of Diff-HySAC (Le et al.,
# RA-L 2025, section 2.2) on the nonprehensile-gym pose-alignment tasks. A single-file reference in
# the style of CleanRL's sac_continuous_action.py, derived line by line from agents/hysac.py (and a
# sibling of agents/diff_hysac.py), so that `diff agents/hysac.py agents/con_hysac.py` shows exactly
# what the consistency policy changes.
# What is not the algorithm (point-cloud backbone, replay buffer, evaluation, checkpoints,
# progress) is the installed library nonprehensile_rl, as CleanRL's agents import cleanrl_utils.
"""Con-HySAC: a location policy over the object points and a 1-2 step consistency motion policy per point.

The action is hybrid: a contact ``location`` (the index of one of the N observed object points)
and a ``motion`` (3,) in [-1, 1]. The actor maps every object point i to a location logit and a
feature f_i on which a consistency model (Karras parameterisation, sigma in [0.002, 80]) is
conditioned (pre-tanh space); it samples in 1-2 steps, each output wrapped in a Gaussian with a
LEARNED, state-conditioned std (floored), and the motion is tanh of the last. The critic maps every
point to Q(s, i, a_i). The optimisation is Diff-HySAC's, unchanged (paper section 2.2): the motion
entropy is estimated by the last sampling step's log-density (tanh Jacobian included; ``--motion-entropy
path``: the sampled path's log-likelihood, per-step average, as the paper), two temperatures
auto-tuned to targets on that scale; expectations over points in closed form.
Evaluation takes the most probable location and the noise-free sampler. Run
``python agents/con_hysac.py --help`` for the arguments; ``--preset cpu`` gives the CPU setting.

The consistency model is trained by the actor loss alone (the paper: "without changing the
optimization process"); there is no consistency-distillation loss, since no data distribution of
good motions exists in online RL. Why the std is learned: a consistency map has no density, and a
fixed std around it would make every step's log-density at the reparameterised sample a constant.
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
    """target entropy of the motion policy at a point, -|A|, on the scale of the estimate (last_step: the last step's log-density; path: the path log-likelihood / n)"""
    consistency_steps: int = 2
    """n, the number of consistency sampling steps (1 or 2; noise levels from Karras' rho = 7 schedule)"""
    min_std: float = 0.05
    """floor of the std of the Gaussian around every consistency output (every std that enters a log-prob)"""
    actor_grad_clip: float = 1.0
    """max gradient norm of the actor (as agents/diff_hysac.py; 0: no clip)"""
    motion_entropy: Literal["path", "last_step"] = "last_step"
    """the motion entropy estimate: last_step (the last step's log-density with the tanh Jacobian) or path (the paper's: the sampler's path log-likelihood / n); docs/agents.md compares them"""


# ----------------------------------------------------------------------------------- networks
class Actor(nn.Module):
    """Actor map: for every object point i a location logit and the feature f_i that conditions the
    point's consistency motion policy. forward -> logits (B, N), feature (B, N, F); the motion is
    ``sample_motion(actor.motion, feature)`` (the sampler runs on any rows of the feature)."""

    def __init__(self, net: str, num_object: int, consistency_steps: int = 2, min_std: float = 0.05):
        super().__init__()
        self.backbone = Backbone(net, num_object)
        self.motion = ConsistencyMotion(
            self.backbone.feature_dim, CONSISTENCY_WIDTHS[net], consistency_steps, min_std
        )
        self.location = Head(self.backbone.feature_dim, 1)

    def forward(self, points, flow, geo=None):
        feature = self.backbone(points, flow, geo)
        return self.location(feature).squeeze(-1), feature


# ----------------------------------------------------------------------------------- the consistency motion policy
SIGMA_MIN, SIGMA_MAX, SIGMA_DATA, RHO = 0.002, 80.0, 0.5, 7.0  # Karras et al. 2022; Song et al. 2023
X0_CLIP = 3.0  # pre-tanh units: tanh(3) = 0.995 (a [-1, 1] clip here would cap |motion| at tanh(1) = 0.76)
CON_LOG_STD_MAX = 0.0  # the Gaussian around an output is never wider than the data's N(0, I) scale
# the network's Mish MLP per network preset: the widths of agents/diff_hysac.py's noise predictor
CONSISTENCY_WIDTHS = {"paper": (256, 256, 256), "small": (128, 128, 128), "tiny": (128, 128)}


def karras_sigmas(n: int) -> list[float]:
    """The n sampling noise levels tau_1 = sigma_max > ... > tau_n (Karras et al. 2022, Eq. 5, with
    n + 1 levels down to sigma_min, the last dropped: re-noising to sigma_min would be a no-op):
    tau_j = (sigma_max^(1/rho) + (j - 1)/n (sigma_min^(1/rho) - sigma_max^(1/rho)))^rho; n = 2: (80, 2.51)."""
    return [
        (SIGMA_MAX ** (1 / RHO) + j / n * (SIGMA_MIN ** (1 / RHO) - SIGMA_MAX ** (1 / RHO))) ** RHO
        for j in range(n)
    ]


def consistency_coefficients(sigma: float) -> tuple[float, float, float]:
    """c_skip, c_out, c_in of the consistency parameterisation (Song et al. 2023, Appendix C):
    c_skip = sd^2 / ((s - smin)^2 + sd^2), c_out = (s - smin) sd / sqrt(s^2 + sd^2),
    c_in = 1 / sqrt(s^2 + sd^2); at s = sigma_min c_skip = 1, c_out = 0: f(x, sigma_min) = x."""
    c_skip = SIGMA_DATA**2 / ((sigma - SIGMA_MIN) ** 2 + SIGMA_DATA**2)
    c_out = (sigma - SIGMA_MIN) * SIGMA_DATA / (sigma**2 + SIGMA_DATA**2) ** 0.5
    c_in = 1 / (sigma**2 + SIGMA_DATA**2) ** 0.5
    return c_skip, c_out, c_in


class ConsistencyMotion(nn.Module):
    """The per-point consistency motion policy (Song et al. 2023; paper section 2.2, Con-HySAC): a
    consistency map f_theta(x, sigma, f) in pre-tanh space conditioned on a point's actor feature
    f (..., F), sampled in 1-2 steps, with a Gaussian of LEARNED std around each output so that
    log p of every step is defined (a consistency map alone has no density); the motion is tanh.

    Network as agents/diff_hysac.py's noise predictor: noise-level embedding 16 -> 32 -> 16 of
    c_noise = ln(sigma) / 4 (EDM), then [c_in x, emb, f] -> Mish MLP -> F_theta (3) and the raw
    log-std (3); the first layer split by input (its f part once per sampler). One step at level tau:
      mu      = c_skip(tau) x + c_out(tau) F_theta(c_in(tau) x, c_noise(tau), f)  (clipped to +-X0_CLIP if re-noised)
      sigma   = exp(log min_std + (CON_LOG_STD_MAX - log min_std) sigmoid(raw))  in [min_std, 1]
      a       = mu + sigma z,  z ~ N(0, I)             (the Gaussian around the consistency output)
    Sampling (Song et al. 2023, Algorithm 1): x = sigma_max z_0, a = step(x, sigma_max); then for
    each further tau: x = a + sqrt(tau^2 - sigma_min^2) z', a = step(x, tau). The re-noising has a
    fixed std and is the sampler's own (its log-density is parameter-free, left out like the prior).
    """

    def __init__(self, feature_dim: int, widths: tuple[int, ...], steps: int, min_std: float):
        super().__init__()
        self.steps, self.min_std, self.sigmas = steps, min_std, karras_sigmas(steps)
        self.time_mlp = nn.Sequential(SinusoidalPosEmb(16), Linear(16, 32), Mish(), Linear(32, 16))
        self.cond = Linear(feature_dim, widths[0])  # the f part of the first layer (with its bias)
        self.inp_x = Linear(3, widths[0], bias=False)  # the c_in x part
        self.inp_t = Linear(16, widths[0], bias=False)  # the emb(c_noise) part
        layers: list[nn.Module] = [Mish()]
        for i in range(len(widths) - 1):
            layers += [Linear(widths[i], widths[i + 1]), Mish()]
        self.mid = nn.Sequential(*layers)
        self.out = Linear(widths[-1], 6)

    def consistency_map(self, x, sigma: float, cond) -> tuple[torch.Tensor, torch.Tensor]:
        """f_theta(x, sigma) (..., 3) float32 (unclipped) and the raw log-std (..., 3) of the Gaussian
        around it, x (..., 3), cond = self.cond(f) (..., W)."""
        c_skip, c_out, c_in = consistency_coefficients(sigma)
        c_noise = torch.full((1,), 0.25 * float(np.log(sigma)), device=x.device)
        h = self.mid(cond + self.inp_x(c_in * x) + self.inp_t(self.time_mlp(c_noise)))
        with torch.autocast(h.device.type, enabled=False):  # the outputs in float32 (as `head`)
            out, raw_log_std = self.out(h.float()).chunk(2, -1)
        return c_skip * x + c_out * out, raw_log_std  # the skip connection makes f(x, sigma_min) = x

    def step_distribution(self, x, sigma: float, cond, last: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and std (..., 3) of the Gaussian around the consistency output; every std >= min_std.
        The output is clipped at +-X0_CLIP before a re-noising step, not at the last one: there it is
        the motion's mean, and a clamp would leave it no gradient past the clip (a dead zone); tanh
        bounds the motion."""
        f, raw_log_std = self.consistency_map(x, sigma, cond)
        mean = f if last else f.clamp(-X0_CLIP, X0_CLIP)
        lo = float(np.log(self.min_std))
        return mean, torch.exp(lo + (CON_LOG_STD_MAX - lo) * torch.sigmoid(raw_log_std))

    def chain(self, feature, deterministic: bool = False, trace: bool = False, estimator: str = "path"):
        """Run the 1-2 step sampler at every row of feature (..., F).

        Returns the motion tanh(a) (..., 3), a log-likelihood (...,) and a trace (or None).
        estimator "path": the log-likelihood of the sampled path
          log pi(path) = sum_{j=1..n} log N(a_j; mu_j, sigma_j^2) - sum_axes log(1 - tanh(a_n)^2 + 1e-6),
        the paper's section 2.1 entropy term with each consistency step a Gaussian; "last_step": the
        last step's term alone with the same Jacobian, whose expectation bounds the executed
        motion's log-density from above (its entropy from below: H(a_n) >= H(a_n | x_n)), where the
        path also credits the first step's std, which the re-noising to tau_2 swamps. Both with the
        tanh Jacobian of the squashing (the final action is never clamped). Gradients flow through
        every step. deterministic: every z = 0 (x = 0 at sigma_max, no re-noising: the noise-free
        sampler). trace: the lists x (each step's input), mean, std and z, for the tests."""
        if estimator not in ("path", "last_step"):
            raise ValueError(f"estimator: must be 'path' or 'last_step', got {estimator!r}")
        cond = self.cond(feature)
        noise = (lambda t: torch.zeros_like(t)) if deterministic else torch.randn_like
        a = torch.zeros(*feature.shape[:-1], 3, device=feature.device)
        log_prob = torch.zeros(feature.shape[:-1], device=feature.device)
        record = {"x": [], "mean": [], "std": [], "z": []} if trace else None
        for j, tau in enumerate(self.sigmas):
            # x = sigma_max z_0 at the first step, a + sqrt(tau^2 - sigma_min^2) z' after (Algorithm 1)
            x = SIGMA_MAX * noise(a) if j == 0 else a + (tau**2 - SIGMA_MIN**2) ** 0.5 * noise(a)
            last = j == len(self.sigmas) - 1
            mean, std = self.step_distribution(x, tau, cond, last)
            z = noise(mean)
            a = mean + std * z  # reparameterised: a_j = f_theta(x_j, tau_j) + sigma_theta z
            step_log_prob = (-0.5 * z**2 - std.log() - 0.5 * np.log(2 * np.pi)).sum(-1)
            log_prob = log_prob + step_log_prob if estimator == "path" or last else log_prob
            if trace:
                for key, value in (("x", x), ("mean", mean), ("std", std), ("z", z)):
                    record[key].append(value)
        log_prob = log_prob - torch.log(1 - torch.tanh(a) ** 2 + 1e-6).sum(-1)  # tanh with its Jacobian
        return torch.tanh(a), log_prob, record


def sample_motion(
    motion: ConsistencyMotion, feature: torch.Tensor, estimator: str = "path"
) -> tuple[torch.Tensor, torch.Tensor]:
    """Reparameterised a ~ pi_m(. | s, i) by the sampler at every row of feature (..., F); returns
    a (..., 3) and the log pi_m estimate (...,): "path", on the per-step scale, the path
    log-likelihood / n, so that the target entropy -|A| keeps its meaning; "last_step", the last
    step's log-density. With n = 1 both are the log-density of a tanh-Gaussian GIVEN the starting
    noise x = 80 z0; the motion policy itself is a mixture of such Gaussians over z0, not one."""
    a, log_prob, _ = motion.chain(feature, estimator=estimator)
    return a, log_prob / motion.steps if estimator == "path" else log_prob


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
    """Sample the hybrid policy: location ~ pi_loc, motion ~ pi_m(. | s, location) by the sampler;
    deterministic: the most probable location and the noise-free sampler. Returns location (B,) int64
    and motion (B, 3) float32 numpy arrays. The critic is not needed: the location is the actor's."""
    with torch.autocast(points.device.type, dtype=torch.bfloat16, enabled=args.bf16):
        logits, feature = actor(points, flow, cloud_geometry(points, args.num_points, args.net))
        logits = logits.float()
        if deterministic:
            location = logits.argmax(-1)
        else:
            location = torch.multinomial(F.softmax(logits, -1), 1).squeeze(-1)
        rows = torch.arange(len(location), device=location.device)
        feature = feature[rows, location]  # (B, F): the sampler runs at the chosen point only
        motion = actor.motion.chain(feature, deterministic)[0]
    return location.cpu().numpy(), motion.float().cpu().numpy().astype(np.float32)


# ----------------------------------------------------------------------------------- the update equations
def soft_target(
    reward, terminated, next_logits, min_qf_next, next_motion_log_prob, alpha_loc, alpha_m, gamma: float
) -> torch.Tensor:
    """Con-HySAC's critic target (paper section 2.2, y_t with the sampler's entropy term), (B,): reward,
    terminated (B,); at s', next_logits (B, N) of pi_loc, min_qf_next (B, N) = min(Q1', Q2')(s', i, a'_i)
    and next_motion_log_prob (B, N) = the motion's log-density estimate (``sample_motion``: the last
    step's, or with --motion-entropy path the path log-likelihood / n) of a'_i ~ pi_m(. | s', i), sampled
    by the consistency sampler at EVERY point. The soft value, in closed form over the locations:
    V(s') = sum_i pi_loc(i|s') [Q'_i - alpha_loc log pi_loc(i|s') - alpha_m log pi_m(a'_i|s', i)];
    y = r + gamma (1 - terminated) V(s'). Not clamped (unlike HACMan): the entropy bonus can make
    a soft value positive."""
    log_pi = F.log_softmax(next_logits, -1)
    next_v = (log_pi.exp() * (min_qf_next - alpha_loc * log_pi - alpha_m * next_motion_log_prob)).sum(-1)
    return reward + gamma * (1.0 - terminated) * next_v


def hysac_actor_loss(logits, min_qf_pi, motion_log_prob, alpha_loc, alpha_m):
    """Con-HySAC's actor loss (the paper's section 2.2 Diff-HySAC J_i with the consistency model, summed
    over the points with the location probabilities; alpha_1 = alpha_loc, alpha_2 = alpha_m):
    J = mean_batch sum_i pi_loc(i|s) [alpha_loc log pi_loc(i|s) + alpha_m log pi_m(a_i,n|s, i) - Q(s, i, a_i,n)],
    log pi_m the estimate of ``sample_motion``: the last step's log p_theta(a_i,n | x_i,n, tau_n, s) with
    the tanh Jacobian (the default), or with --motion-entropy path the paper's per-step average
    (1/n) sum_j log p_theta(a_i,j | x_i,j, tau_j, s) (alpha_2 = alpha_m / n),
    logits, min_qf_pi, motion_log_prob (B, N) with a_i reparameterised through every sampling step. The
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
    actor = Actor(args.net, N, args.consistency_steps, args.min_std).to(device)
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
    run.banner(actor.backbone, f"{args.consistency_steps} consistency steps")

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
                # a'_i ~ pi_m(. | s', i) by the consistency sampler at every point: (B, N, 3), log-probs / n (B, N)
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
                    # reparameterised a_i ~ pi_m(. | s, i) through every sampling step at every point
                    motion_pi, motion_log_prob = sample_motion(actor.motion, feature, args.motion_entropy)
                    qf1_pi, qf2_pi = qf.heads(q_feature, motion_pi)  # (B, N)
                actor_loss, log_pi = hysac_actor_loss(
                    logits, torch.min(qf1_pi, qf2_pi), motion_log_prob, alpha_loc, alpha_m
                )
                actor_optimizer.zero_grad()
                # paper section 2.1's gradient: -dQ/da da/dtheta + sum_j d log p_theta(a_j | x_j, tau_j, s)/dtheta
                actor_loss.backward(inputs=list(actor.parameters()))  # not into the critic's weights
                if args.actor_grad_clip > 0:  # as agents/diff_hysac.py (Diffusion-QL clips its actor)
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
