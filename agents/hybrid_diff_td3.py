# HybridDiff-TD3, the paper's diffusion baseline (Le et al., RA-L 2025, section 3: HACMan's HybridTD3
# with a diffusion motion actor) on the nonprehensile-gym pose-alignment tasks. A single-file
# reference in the style of CleanRL's td3_continuous_action.py, derived line by line from
# agents/hacman.py, so that `diff agents/hacman.py agents/hybrid_diff_td3.py` shows exactly what the
# diffusion actor changes.
# What is not the algorithm (point-cloud backbone, replay buffer, evaluation, checkpoints,
# progress) is the installed library nonprehensile_rl, as CleanRL's agents import cleanrl_utils.
"""HybridDiff-TD3: HACMan's HybridTD3 whose per-point motion actor is a K-step diffusion chain.

The action is hybrid: a contact ``location`` (the index of one of the N observed object points)
and a ``motion`` (3,) in [-1, 1]. The actor maps every object point i to a motion a_i by a K-step
denoising chain conditioned on the point's feature (VP schedule; by default each step but the last
adds the posterior's fixed std, --no-chain-noise: deterministic steps; started from a^K ~ N(0, I) in
training and a^K = 0 in evaluation); the critic maps every point to Q(s, i, a_i).
The location is chosen from the critic map: softmax(Q1 / T) (T = 0.1) with epsilon-uniform
exploration while training, argmax in evaluation. No entropy terms: the actor loss is HACMan's,
differentiated through the whole chain; the target keeps TD3's smoothing noise. Run
``python agents/hybrid_diff_td3.py --help`` for the arguments; ``--preset cpu`` gives the CPU setting.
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
    diffusion_steps: int = 5
    """K, the number of denoising steps of the motion chain (Diffusion-QL uses 5 with the VP schedule)"""
    chain_noise: bool = True
    """sample the chain as Diffusion-QL does (the DDPM posterior's fixed std at every step but the last); False: only a^K is random"""
    actor_grad_clip: float = 1.0
    """max gradient norm of the actor (Diffusion-QL): K chained steps amplify gradients (0: no clip)"""


# ----------------------------------------------------------------------------------- networks
class Actor(nn.Module):
    """Actor map: a motion a_i in [-1, 1]^3 for every object point i, by a K-step diffusion chain
    conditioned on the point's feature. forward -> (B, N, 3); deterministic: the noise-free chain."""

    def __init__(self, net: str, num_object: int, diffusion_steps: int = 5, chain_noise: bool = True):
        super().__init__()
        self.backbone = Backbone(net, num_object)
        self.motion = DiffusionMotion(self.backbone.feature_dim, DIFFUSION_WIDTHS[net], diffusion_steps, chain_noise)

    def forward(self, points, flow, geo=None, deterministic: bool = False):
        return self.motion.chain(self.backbone(points, flow, geo), deterministic)


# ----------------------------------------------------------------------------------- the diffusion motion policy
VP_BETA_MIN, VP_BETA_MAX = 0.1, 10.0
X0_CLIP = 3.0  # pre-tanh units: tanh(3) = 0.995 (a [-1, 1] clip here would cap |motion| at tanh(1) = 0.76)
# the noise predictor's Mish MLP per network preset (as agents/diff_hysac.py: paper is Diffusion-QL's 3 x 256)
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
    """The per-point diffusion motion policy of the TD3 baseline: a K-step reverse chain in pre-tanh
    space conditioned on a point's actor feature f (..., F); the motion is tanh(a^0).

    Noise predictor as agents/diff_hysac.py (Diffusion-QL: step embedding 16 -> 32 -> 16, then
    [a^k, emb(k), f] -> Mish MLP -> eps_theta (3); the first layer split by input, its f part once
    per chain). Sampled as Diffusion-QL samples (Wang et al. 2023, ``p_sample``): each step the DDPM
    posterior mean plus the posterior's FIXED std, none at the last step (TD3 has no entropy, so
    there is no std to learn), k = K..1,
      a0_hat  = clip((a^k - sqrt(1 - alpha_bar_k) eps_theta) / sqrt(alpha_bar_k), +-X0_CLIP)   (DDPM Eq. 15)
      a^(k-1) = coef_x0_k a0_hat + coef_xk_k a^k + [k > 1] sqrt(posterior_var_k) z            (DDPM Eq. 7)
    with no clip at k = 1, whose a0_hat is the pre-tanh action (see ``step``). The chain starts
    from a^K ~ N(0, I) in training and from a^K = 0, z = 0 in evaluation (the noise-free chain).
    chain_noise=False: only a^K is random (a deterministic map of the starting noise).
    """

    def __init__(self, feature_dim: int, widths: tuple[int, ...], K: int, chain_noise: bool = True):
        super().__init__()
        self.K, self.chain_noise = K, chain_noise
        self.time_mlp = nn.Sequential(SinusoidalPosEmb(16), Linear(16, 32), Mish(), Linear(32, 16))
        self.cond = Linear(feature_dim, widths[0])  # the f part of the first layer (with its bias)
        self.inp_x = Linear(3, widths[0], bias=False)  # the a^k part
        self.inp_t = Linear(16, widths[0], bias=False)  # the emb(k) part
        layers: list[nn.Module] = [Mish()]
        for i in range(len(widths) - 1):
            layers += [Linear(widths[i], widths[i + 1]), Mish()]
        self.mid = nn.Sequential(*layers)
        self.out = Linear(widths[-1], 3)
        for name, t in vp_schedule(K).items():
            self.register_buffer(name, t)

    def step(self, x, k: int, cond) -> torch.Tensor:
        """a^(k-1) (..., 3) float32 from a^k = x (..., 3) and cond = self.cond(f) (..., W)."""
        emb = self.time_mlp(torch.full((1,), float(k), device=x.device))  # (1, 16): one per step
        h = self.mid(cond + self.inp_x(x) + self.inp_t(emb))
        with torch.autocast(h.device.type, enabled=False):  # the output in float32 (as `head`)
            eps = self.out(h.float())
        i = k - 1
        x0 = (x - (1 - self.alpha_bars[i]).sqrt() * eps) / self.alpha_bars[i].sqrt()  # DDPM Eq. 15
        if k > 1:
            # clipping the predicted clean action keeps the intermediate steps bounded; not at the last
            # step, where a^0 = x0_hat (coef_xk_1 = 0) is the action itself: a clamped a^0 has zero
            # gradient, so a deterministic policy gradient that pushes it past the clip leaves it there
            # for good (seed 1 with the clip at k = 1: 55 % of its motion axes exactly at tanh(3) at 35k
            # steps; without it, none left there by 15k: README). tanh bounds the motion, as in
            # HACMan's actor.
            x0 = x0.clamp(-X0_CLIP, X0_CLIP)
        return self.coef_x0[i] * x0 + self.coef_xk[i] * x  # DDPM Eq. 7, the posterior mean

    def chain(self, feature, deterministic: bool = False) -> torch.Tensor:
        """The motion tanh(a^0) (..., 3) of the chain a^K -> a^0 at every row of feature (..., F);
        gradients flow through every step (the actor loss differentiates Q through the chain)."""
        x = torch.zeros(*feature.shape[:-1], 3, device=feature.device)
        if not deterministic:
            x = torch.randn_like(x)
        cond = self.cond(feature)
        for k in range(self.K, 0, -1):
            x = self.step(x, k, cond)
            if k > 1 and self.chain_noise and not deterministic:  # reparameterised: Q's gradient passes
                x = x + self.posterior_var[k - 1].sqrt() * torch.randn_like(x)
        return torch.tanh(x)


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
        # (B, N, 3): the actor map by the chain at every point (the critic map needs all), no added
        # exploration noise (as HACMan): the chain's random start a^K is the policy's own randomness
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
    actor = Actor(args.net, N, args.diffusion_steps, args.chain_noise).to(device)
    qf = TwinCritic(args.net, N).to(device)
    run.load_networks(actor=actor, qf=qf)
    actor_target, qf_target = copy.deepcopy(actor), copy.deepcopy(qf)
    for p in (*actor_target.parameters(), *qf_target.parameters()):
        p.requires_grad_(False)
    q_optimizer = torch.optim.Adam(qf.parameters(), lr=args.q_lr, foreach=True)
    actor_optimizer = torch.optim.Adam(actor.parameters(), lr=args.policy_lr, foreach=True)
    run.banner(actor.backbone, f"K = {args.diffusion_steps} denoising steps")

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
                next_motion = smoothed_target_motion(  # (B, N, 3): the target chain from a fresh a'^K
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
                    # a_i through the whole chain at every point: -dQ1/da^0 da^0/dtheta reaches every step
                    qf1_pi = qf.q1_map(q_feature, actor(points, flow, geo))  # (B, N)
                actor_loss, weights = hacman_actor_loss(qf1_pi, args.temperature, args.location_weight_grad)
                actor_optimizer.zero_grad()
                actor_loss.backward(inputs=list(actor.parameters()))  # not into the critic's weights
                if args.actor_grad_clip > 0:  # K chained steps amplify gradients (Diffusion-QL clips)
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
