# HySAC, the hybrid soft actor-critic of Diff-HySAC (Le et al., RA-L 2025, section 2.2), on the
# nonprehensile-gym pose-alignment tasks. A single-file reference in the style of CleanRL's
# sac_continuous_action.py and sac_atari.py, derived line by line from agents/hacman.py, so that
# `diff agents/hacman.py agents/hysac.py` shows exactly what the hybrid soft actor-critic changes.
# What is not the algorithm (point-cloud backbone, replay buffer, evaluation, checkpoints,
# progress) is the installed library nonprehensile_rl, as CleanRL's agents import cleanrl_utils.
"""HySAC: a location policy over the object points and a tanh-Gaussian motion policy per point.

The action is hybrid: a contact ``location`` (the index of one of the N observed object points)
and a ``motion`` (3,) in [-1, 1]. The actor maps every object point i to a location logit and
a tanh-Gaussian motion policy pi_m(. | s, i); the critic maps every point to Q(s, i, a_i).
The objective carries the joint entropy H = H(pi_loc) + sum_i pi_loc(i) H(pi_m(. | s, i)) with
two temperatures, each auto-tuned to its own target; expectations over points are computed in
closed form with the probabilities (summed over points, averaged over the batch). Evaluation
takes the most probable location and the mean motion. Run ``python agents/hysac.py --help`` for
the arguments; ``--preset cpu`` gives the CPU-sized setting of the README.
"""

from __future__ import annotations

import copy
import os
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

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
    """target entropy of the motion policy at a point, -|A|"""


# ----------------------------------------------------------------------------------- networks
LOG_STD_MAX, LOG_STD_MIN = 2, -5


class Actor(nn.Module):
    """Actor map: for every object point i a location logit and the mean and log-std of a
    tanh-Gaussian motion policy. forward -> logits (B, N), mean (B, N, 3), log_std (B, N, 3)."""

    def __init__(self, net: str, num_object: int):
        super().__init__()
        self.backbone = Backbone(net, num_object)
        self.motion = Head(self.backbone.feature_dim, 6)
        self.location = Head(self.backbone.feature_dim, 1)

    def forward(self, points, flow, geo=None):
        feature = self.backbone(points, flow, geo)
        mean, log_std = self.motion(feature).chunk(2, -1)
        # CleanRL's soft bound of the log-std to [LOG_STD_MIN, LOG_STD_MAX]
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(log_std) + 1)
        return self.location(feature).squeeze(-1), mean, log_std


def tanh_gaussian_log_prob(u: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """log pi_m(a) of a = tanh(u), u ~ N(mean, std^2), summed over the 3 motion axes, (...,):
    the Gaussian log-density minus the log-Jacobian of tanh, log(1 - tanh(u)^2 + 1e-6) (CleanRL)."""
    gaussian = -0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - 0.5 * np.log(2 * np.pi)
    return (gaussian - torch.log(1 - torch.tanh(u) ** 2 + 1e-6)).sum(-1)


def sample_motion(mean: torch.Tensor, log_std: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Reparameterised a = tanh(mean + std * eps) at every point; returns a (..., 3), log pi_m(a) (...)."""
    u = mean + log_std.exp() * torch.randn_like(mean)
    return torch.tanh(u), tanh_gaussian_log_prob(u, mean, log_std)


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
    """Sample the hybrid policy: location ~ pi_loc, motion ~ pi_m(. | s, location); deterministic:
    the most probable location and the mean motion tanh(mean). Returns location (B,) int64 and
    motion (B, 3) float32 numpy arrays. The critic is not needed: the location is the actor's."""
    with torch.autocast(points.device.type, dtype=torch.bfloat16, enabled=args.bf16):
        logits, mean, log_std = actor(points, flow, cloud_geometry(points, args.num_points, args.net))
    logits, mean, log_std = logits.float(), mean.float(), log_std.float()
    if deterministic:
        location = logits.argmax(-1)
    else:
        location = torch.multinomial(F.softmax(logits, -1), 1).squeeze(-1)
    rows = torch.arange(len(location), device=location.device)
    mean, log_std = mean[rows, location], log_std[rows, location]  # (B, 3) at the chosen point
    motion = torch.tanh(mean) if deterministic else sample_motion(mean, log_std)[0]
    return location.cpu().numpy(), motion.cpu().numpy().astype(np.float32)


# ----------------------------------------------------------------------------------- the update equations
def soft_target(
    reward, terminated, next_logits, min_qf_next, next_motion_log_prob, alpha_loc, alpha_m, gamma: float
) -> torch.Tensor:
    """HySAC's critic target (the paper's y_t, section 2.2, with one temperature per entropy term
    where the paper writes one alpha for their sum, as in hybrid SAC (Delalleau et al. 2019), each auto-tuned),
    (B,): reward, terminated (B,); at s', next_logits (B, N) of pi_loc,
    min_qf_next (B, N) = min(Q1', Q2')(s', i, a'_i) and next_motion_log_prob (B, N) = log pi_m(a'_i | s', i)
    with a'_i ~ pi_m(. | s', i) at EVERY point. The soft value, in closed form over the locations:
    V(s') = sum_i pi_loc(i|s') [Q'_i - alpha_loc log pi_loc(i|s') - alpha_m log pi_m(a'_i|s', i)];
    y = r + gamma (1 - terminated) V(s'). Not clamped (unlike HACMan): the entropy bonus can make
    a soft value positive."""
    log_pi = F.log_softmax(next_logits, -1)
    next_v = (log_pi.exp() * (min_qf_next - alpha_loc * log_pi - alpha_m * next_motion_log_prob)).sum(-1)
    return reward + gamma * (1.0 - terminated) * next_v


def hysac_actor_loss(logits, min_qf_pi, motion_log_prob, alpha_loc, alpha_m):
    """HySAC's actor loss (the paper's J_i, section 2.2, summed over the points with the location
    probabilities; the paper's alpha log pi_i split as alpha_loc log pi_loc + alpha_m log pi_m):
    J = mean_batch sum_i pi_loc(i|s) [alpha_loc log pi_loc(i|s) + alpha_m log pi_m(a_i|s, i) - Q(s, i, a_i)],
    logits, min_qf_pi, motion_log_prob (B, N) with a_i reparameterised. The location probabilities
    and the motions both receive gradients. Returns loss, log pi_loc (B, N)."""
    log_pi = F.log_softmax(logits, -1)
    return (log_pi.exp() * (alpha_loc * log_pi + alpha_m * motion_log_prob - min_qf_pi)).sum(
        -1
    ).mean(), log_pi


def temperature_losses(
    log_alpha_loc, log_alpha_m, log_pi, motion_log_prob, target_loc: float, target_m: float
):
    """The two temperature losses (CleanRL's, on alpha itself), log_pi and motion_log_prob (B, N):
    loss_loc = mean_b -alpha_loc (sum_i pi_i log pi_i + target_loc)         (location entropy vs its target)
    loss_m   = mean_b -alpha_m (sum_i pi_i log pi_m(a_i|s, i) + target_m)   (expected motion entropy vs -|A|)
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
    actor = Actor(args.net, N).to(device)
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
    run.banner(actor.backbone)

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
                next_logits, next_mean, next_log_std = actor(next_points, next_flow, next_geo)
                # a'_i ~ pi_m(. | s', i) at every point: (B, N, 3), log-probs (B, N)
                next_motion, next_motion_log_prob = sample_motion(next_mean, next_log_std)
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
                    logits, mean, log_std = actor(points, flow, geo)
                    # reparameterised a_i ~ pi_m(. | s, i) at every point
                    motion_pi, motion_log_prob = sample_motion(mean, log_std)
                    qf1_pi, qf2_pi = qf.heads(q_feature, motion_pi)  # (B, N)
                actor_loss, log_pi = hysac_actor_loss(
                    logits, torch.min(qf1_pi, qf2_pi), motion_log_prob, alpha_loc, alpha_m
                )
                actor_optimizer.zero_grad()
                actor_loss.backward(inputs=list(actor.parameters()))  # not into the critic's weights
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
