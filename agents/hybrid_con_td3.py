# HybridCon-TD3, the paper's consistency baseline (Le et al., RA-L 2025, section 3: HACMan's
# HybridTD3 with a consistency motion actor) on the nonprehensile-gym pose-alignment tasks. A
# single-file reference in the style of CleanRL's td3_continuous_action.py, derived line by line from
# agents/hacman.py (a sibling of agents/hybrid_diff_td3.py), so that `diff agents/hacman.py
# agents/hybrid_con_td3.py` shows exactly what the consistency actor changes.
# What is not the algorithm (point-cloud backbone, replay buffer, evaluation, checkpoints,
# progress) is the installed library nonprehensile_rl, as CleanRL's agents import cleanrl_utils.
"""HybridCon-TD3: HACMan's HybridTD3 whose per-point motion actor is a 1-2 step consistency model.

The action is hybrid: a contact ``location`` (the index of one of the N observed object points)
and a ``motion`` (3,) in [-1, 1]. The actor maps every object point i to a motion a_i by a
consistency model conditioned on the point's feature (Karras parameterisation, sigma in
[0.002, 80], 1-2 sampling steps from random noise in training, noise-free in evaluation); the
critic maps every point to Q(s, i, a_i). The location is chosen from the critic map:
softmax(Q1 / T) (T = 0.1) with epsilon-uniform exploration while training, argmax in evaluation.
No entropy terms: the actor loss is HACMan's, differentiated through the sampler; the target keeps
TD3's smoothing noise. Run ``python agents/hybrid_con_td3.py --help`` for the arguments;
``--preset cpu`` gives the CPU setting.
"""

from __future__ import annotations

import copy
import os
from dataclasses import dataclass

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
    policy_frequency: int = 4
    """the frequency of training the policy (delayed), in critic updates"""
    target_network_frequency: int = 4
    """the frequency of updates for the target networks, in critic updates"""
    temperature: float = 0.1
    """T of the location distribution softmax(Q1 / T)"""
    location_weight_grad: bool = False
    """differentiate the actor loss through softmax(Q1 / T) too, as HACMan's code does (see hacman_actor_loss)"""
    location_epsilon: float = 0.1
    """probability of a uniformly random location while training"""
    policy_noise: float = 0.2
    """the scale of policy noise (target policy smoothing)"""
    noise_clip: float = 0.5
    """noise clip parameter of the target policy smoothing regularization"""
    consistency_steps: int = 2
    """n, the number of consistency sampling steps (1 or 2; noise levels from Karras' rho = 7 schedule)"""
    actor_grad_clip: float = 1.0
    """max gradient norm of the actor (as agents/hybrid_diff_td3.py; 0: no clip)"""


# ----------------------------------------------------------------------------------- networks
class Actor(nn.Module):
    """Actor map: a motion a_i in [-1, 1]^3 for every object point i, by a 1-2 step consistency
    model conditioned on the point's feature. forward -> (B, N, 3); deterministic: the noise-free sampler."""

    def __init__(self, net: str, num_object: int, consistency_steps: int = 2):
        super().__init__()
        self.backbone = Backbone(net, num_object)
        self.motion = ConsistencyMotion(self.backbone.feature_dim, CONSISTENCY_WIDTHS[net], consistency_steps)

    def forward(self, points, flow, geo=None, deterministic: bool = False):
        return self.motion.chain(self.backbone(points, flow, geo), deterministic)


# ----------------------------------------------------------------------------------- the consistency motion policy
SIGMA_MIN, SIGMA_MAX, SIGMA_DATA, RHO = 0.002, 80.0, 0.5, 7.0  # Karras et al. 2022; Song et al. 2023
X0_CLIP = 3.0  # pre-tanh units: tanh(3) = 0.995 (a [-1, 1] clip here would cap |motion| at tanh(1) = 0.76)
# the network's Mish MLP per network preset (as agents/con_hysac.py)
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
    """The per-point consistency motion policy of the TD3 baseline (Song et al. 2023): a consistency
    map f_theta(x, sigma, f) in pre-tanh space conditioned on a point's actor feature f (..., F),
    sampled in 1-2 steps; the motion is tanh of the last output. No Gaussian around the outputs (TD3
    needs no density). Network as agents/con_hysac.py: noise-level embedding 16 -> 32 -> 16 of
    c_noise = ln(sigma) / 4 (EDM), then [c_in x, emb, f] -> Mish MLP -> F_theta (3).
      f_theta(x, tau) = c_skip(tau) x + c_out(tau) F_theta(c_in(tau) x, c_noise(tau), f)
    Sampling (Song et al. 2023, Algorithm 1): a = f_theta(sigma_max z_0, sigma_max); then for each
    further tau: a = f_theta(clip(a, +-X0_CLIP) + sqrt(tau^2 - sigma_min^2) z', tau). Training:
    random z; evaluation: every z = 0. The clip acts on the outputs that are re-noised, not on the
    last one, which is the pre-tanh action itself (see ``chain``).
    """

    def __init__(self, feature_dim: int, widths: tuple[int, ...], steps: int):
        super().__init__()
        self.steps, self.sigmas = steps, karras_sigmas(steps)
        self.time_mlp = nn.Sequential(SinusoidalPosEmb(16), Linear(16, 32), Mish(), Linear(32, 16))
        self.cond = Linear(feature_dim, widths[0])  # the f part of the first layer (with its bias)
        self.inp_x = Linear(3, widths[0], bias=False)  # the c_in x part
        self.inp_t = Linear(16, widths[0], bias=False)  # the emb(c_noise) part
        layers: list[nn.Module] = [Mish()]
        for i in range(len(widths) - 1):
            layers += [Linear(widths[i], widths[i + 1]), Mish()]
        self.mid = nn.Sequential(*layers)
        self.out = Linear(widths[-1], 3)

    def consistency_map(self, x, sigma: float, cond) -> torch.Tensor:
        """f_theta(x, sigma) (..., 3) float32 (unclipped), x (..., 3), cond = self.cond(f) (..., W)."""
        c_skip, c_out, c_in = consistency_coefficients(sigma)
        c_noise = torch.full((1,), 0.25 * float(np.log(sigma)), device=x.device)
        h = self.mid(cond + self.inp_x(c_in * x) + self.inp_t(self.time_mlp(c_noise)))
        with torch.autocast(h.device.type, enabled=False):  # the output in float32 (as `head`)
            out = self.out(h.float())
        return c_skip * x + c_out * out  # the skip connection makes f(x, sigma_min) = x

    def chain(self, feature, deterministic: bool = False) -> torch.Tensor:
        """The motion (..., 3) of the 1-2 step sampler at every row of feature (..., F); gradients
        flow through every step (the actor loss differentiates Q through the sampler)."""
        cond = self.cond(feature)
        noise = (lambda t: torch.zeros_like(t)) if deterministic else torch.randn_like
        a = torch.zeros(*feature.shape[:-1], 3, device=feature.device)
        for j, tau in enumerate(self.sigmas):
            # x = sigma_max z_0 at the first step, a + sqrt(tau^2 - sigma_min^2) z' after (Algorithm 1)
            x = SIGMA_MAX * noise(a) if j == 0 else a + (tau**2 - SIGMA_MIN**2) ** 0.5 * noise(a)
            a = self.consistency_map(x, tau, cond)
            if j < len(self.sigmas) - 1:
                # clipping the predicted clean action keeps the re-noised input bounded; not the last
                # output, which is the action itself: a clamped action has zero gradient, so a
                # deterministic policy gradient that pushes it past the clip leaves it there for good
                # (HybridDiff-TD3's first seed-1 run: 55 % of its motion axes locked at tanh(3); README).
                # tanh bounds the motion, as in HACMan's actor and HybridDiff-TD3's chain.
                a = a.clamp(-X0_CLIP, X0_CLIP)
        return torch.tanh(a)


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

    def q1_map(self, feature, motion):
        """Q1 alone (...): HybridTD3's location rule and actor loss read Q1 only (as TD3's)."""
        return self.q1(torch.cat([feature, motion], -1)).squeeze(-1)


# ----------------------------------------------------------------------------------- the policy
@torch.no_grad()
def act(actor, critic, points, flow, args: Args, rng: np.random.Generator | None):
    """HACMan's location rule on the critic map; rng None: deterministic (argmax) evaluation.
    Returns location (B,) int64 and motion (B, 3) float32 numpy arrays."""
    geo = cloud_geometry(points, args.num_points, args.net)
    with torch.autocast(points.device.type, dtype=torch.bfloat16, enabled=args.bf16):
        # (B, N, 3): the actor map by the sampler at every point (the critic map needs all), no added
        # exploration noise (as HACMan): the sampler's random noise is the policy's own randomness
        motion = actor(points, flow, geo, deterministic=rng is None)
        q1 = critic.q1_map(critic.backbone(points, flow, geo), motion)  # (B, N)
    if rng is None:
        location = q1.argmax(-1)
    else:
        # location ~ softmax(Q1 / T); with probability epsilon a uniformly random object point
        location = torch.multinomial(F.softmax(q1 / args.temperature, -1), 1).squeeze(-1)
        explore = torch.from_numpy(rng.random(len(location)) < args.location_epsilon).to(location.device)
        location = torch.where(
            explore,
            torch.from_numpy(rng.integers(0, args.num_points, len(location))).to(location.device),
            location,
        )
    rows = torch.arange(len(location), device=location.device)
    return location.cpu().numpy(), motion[rows, location].cpu().numpy().astype(np.float32)


# ----------------------------------------------------------------------------------- the update equations
def smoothed_target_motion(next_motion: torch.Tensor, policy_noise: float, noise_clip: float) -> torch.Tensor:
    """TD3's target policy smoothing on the target actor map, (B, N, 3):
    a'_i = clip(pi_targ(s')_i + clip(eps, -c, c), -1, 1), eps ~ N(0, policy_noise^2)."""
    noise = (torch.randn_like(next_motion) * policy_noise).clamp(-noise_clip, noise_clip)
    return (next_motion + noise).clamp(-1.0, 1.0)


def td_target(reward, terminated, min_qf_next, gamma: float, temperature: float) -> torch.Tensor:
    """HACMan's target, (B,): reward, terminated (B,); min_qf_next (B, N) = min(Q1', Q2')(s', i, a'_i).
    V(s') = sum_i softmax_i(Q'/T) Q'_i is the value of the location rule (not max_i: it is what the
    policy does); y = r + gamma (1 - terminated) V(s'), clamped to [-20, 0] since rewards are
    -distance <= 0 and episodes are short, so that early wild targets cannot run away."""
    next_v = (F.softmax(min_qf_next / temperature, -1) * min_qf_next).sum(-1)
    return (reward + gamma * (1.0 - terminated) * next_v).clamp(-20.0, 0.0)


def hacman_actor_loss(
    qf1_pi: torch.Tensor, temperature: float, weight_grad: bool = False
) -> tuple[torch.Tensor, torch.Tensor]:
    """Actor loss -mean_batch sum_i w_i Q1_i, w = softmax(Q1 / T), qf1_pi (B, N) = Q1(s, i, pi(s)_i).
    Returns loss, weights.

    By default the weights are held fixed (detached): they are the location rule's, not the actor's,
    so dloss/dQ1_i = -w_i and every point's motion improves, most where the rule would poke.
    weight_grad=True differentiates through them as HACMan's code does (hacman_td3.py, get_actor_loss):
    dloss/dQ1_i = -w_i (1 + (Q1_i - V) / T), V = sum_j w_j Q1_j, which is positive wherever
    Q1_i < V - T: the actor is then pushed to LOWER the value of the motions at the points the rule
    rates below average, to sharpen a softmax it does not own. The default is the one we think right;
    the switch reproduces HACMan."""
    weights = F.softmax((qf1_pi if weight_grad else qf1_pi.detach()) / temperature, -1)
    return -(weights * qf1_pi).sum(-1).mean(), weights


# ----------------------------------------------------------------------------------- training
def train(args: Args) -> dict:
    """Train (or, with --eval-only, evaluate). Returns {"losses": [...], "eval": [...], "run_dir": ...};
    losses: one dict per gradient update (the tests compare them between runs)."""
    run = Run(args)
    device, rng, amp, N = run.device, run.rng, run.amp, args.num_points
    actor = Actor(args.net, N, args.consistency_steps).to(device)
    qf = TwinCritic(args.net, N).to(device)
    run.load_networks(actor=actor, qf=qf)
    actor_target, qf_target = copy.deepcopy(actor), copy.deepcopy(qf)
    for p in (*actor_target.parameters(), *qf_target.parameters()):
        p.requires_grad_(False)
    q_optimizer = torch.optim.Adam(qf.parameters(), lr=args.q_lr, foreach=True)
    actor_optimizer = torch.optim.Adam(actor.parameters(), lr=args.policy_lr, foreach=True)
    run.banner(actor.backbone, f"{args.consistency_steps} consistency steps")

    def policy(points, flow, rng):  # what evaluation runs: rng None the deterministic rule, else the explored one
        return act(actor, qf, points, flow, args, rng)

    if args.eval_only:
        return run.evaluate_only(policy)
    run.start(
        policy,
        actor_target=actor_target,
        qf_target=qf_target,
        actor_optimizer=actor_optimizer,
        q_optimizer=q_optimizer,
    )

    while run.global_step < args.total_timesteps:
        # ALGO LOGIC: put action logic here
        if run.global_step < args.learning_starts:  # uniform warm-up: any object point, any motion
            location = rng.integers(0, N, args.num_envs)
            motion = rng.uniform(-1.0, 1.0, (args.num_envs, 3)).astype(np.float32)
        else:
            location, motion = act(actor, qf, *to_tensor(run.obs, device), args, rng)

        # TRY NOT TO MODIFY: execute the game and log data.
        run.step(location, motion)

        # ALGO LOGIC: training.
        for update in run.updates():
            data = run.rb.sample(args.batch_size, rng)
            (points, flow), (next_points, next_flow) = data["obs"], data["next_obs"]
            geo, next_geo = cloud_geometry(points, N, args.net), cloud_geometry(next_points, N, args.net)
            with torch.no_grad(), amp():
                next_motion = smoothed_target_motion(  # (B, N, 3): the target sampler from fresh noise
                    actor_target(next_points, next_flow, next_geo), args.policy_noise, args.noise_clip
                )
                # Q'_i = min(Q1', Q2')(s', i, a'_i) on the target critic maps, (B, N)
                qf1_next, qf2_next = qf_target.heads(
                    qf_target.backbone(next_points, next_flow, next_geo), next_motion
                )
                next_q_value = td_target(
                    data["reward"],
                    data["terminated"],
                    torch.min(qf1_next, qf2_next),
                    args.gamma,
                    args.temperature,
                )

            # Q_k(s, a) at the stored location and motion; the critic loss is TD3's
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

            if update % args.policy_frequency == 0:  # TD3's delayed policy update
                with torch.no_grad(), amp():  # the critic backbone does not depend on the actor
                    q_feature = qf.backbone(points, flow, geo)
                with amp():
                    # a_i through the whole sampler at every point: -dQ1/da da/dtheta reaches every step
                    qf1_pi = qf.q1_map(q_feature, actor(points, flow, geo))  # (B, N)
                actor_loss, weights = hacman_actor_loss(qf1_pi, args.temperature, args.location_weight_grad)
                actor_optimizer.zero_grad()
                actor_loss.backward(inputs=list(actor.parameters()))  # not into the critic's weights
                if (
                    args.actor_grad_clip > 0
                ):  # as agents/hybrid_diff_td3.py (Diffusion-QL clips its actor)
                    record["actor_grad_norm"] = nn.utils.clip_grad_norm_(
                        actor.parameters(), args.actor_grad_clip
                    ).item()
                actor_optimizer.step()
                record["actor_loss"] = actor_loss.item()
                # entropy of the location rule softmax(Q1 / T): how peaked HACMan's choice is
                record["location_entropy"] = -(weights * torch.log(weights + 1e-12)).sum(-1).mean().item()

            if update % args.target_network_frequency == 0:  # Polyak averaging
                with torch.no_grad():  # theta' <- (1 - tau) theta' + tau theta, all tensors in one call each
                    targets = list(qf_target.parameters())
                    torch._foreach_mul_(targets, 1 - args.tau)
                    torch._foreach_add_(targets, torch._foreach_mul(list(qf.parameters()), args.tau))
                    targets = list(actor_target.parameters())
                    torch._foreach_mul_(targets, 1 - args.tau)
                    torch._foreach_add_(targets, torch._foreach_mul(list(actor.parameters()), args.tau))
            run.log(record)

        run.end_step()  # charts, evaluation, checkpoint

    return run.finish()


if __name__ == "__main__":
    main(train, Args)
