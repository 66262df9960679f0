"""Where does a diffusion or consistency motion policy's noise go: does it reach the motion?

The max-entropy agents tune their motion temperature on the chain's log-likelihood of the sampled
path (per step: / K). That counts every step's noise, also the noise a later step erases. This
experiment looks inside trained Diff-HySAC and Con-HySAC models (``--save-model`` files; the agent is
read from the file name). At the most probable point i* of each of ``--states`` start states
(``reset(seed=s)``), from ``--samples`` chains it reports:

- the mean std of every step, first (k = K) to last (k = 1), against the floor ``min_std``;
- H_last: the entropy of the last step's Gaussian alone, 3 (log(2 pi e) / 2 + mean log sigma_1);
- H(a0): the kNN (Kozachenko-Leonenko) entropy of the pre-tanh motion a^0 = mu_1 + sigma_1 z_1;
- H(motion): the kNN entropy of the executed motion tanh(a^0);
- the agent's own per-step estimate, -mean log pi(path) / K, the quantity tuned to -|A| = -3;
- at clip: over every object point (one chain each), the share of the last step's mean's axes at the
  x0 clip (|mu_1| = X0_CLIP = 3 pre-tanh): there the mean has zero gradient and only that step's
  std is trained (the lock that can stall a chain's motion);
- Diff-HySAC only: DIME's lower bound on H(a0) (Celik et al., 2025), the alternative estimator: the
  path's entropy less the part the DDPM forward process q(a^1:K | a^0) explains
  (``dime_bound``). Where it sits close to the kNN H(a0) it reads the motion's entropy, so a
  temperature tuned on it would act on the motion itself.

H(a0) close to H_last means the earlier steps' noise is erased: the motion is only as wide as the
last step's std.

    python experiments/chain_noise.py runs/PoseAlignCubePlanar-v0__diff_hysac__1__*/diff_hysac.cleanrl_model \\
        runs/PoseAlignCubePlanar-v0__con_hysac__1__*/con_hysac.cleanrl_model
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from experiments import diversity
from nonprehensile_rl.envs import env_kwargs, to_tensor
from nonprehensile_rl.pointnet import cloud_geometry


def _log_normal(x: torch.Tensor, mean, std) -> torch.Tensor:
    """log N(x; mean, std^2 I) summed over the last axis, float32 (...,)."""
    return (-0.5 * ((x - mean) / std) ** 2 - torch.log(torch.as_tensor(std)) - 0.5 * np.log(2 * np.pi)).sum(-1)


def dime_bound(motion, trace: dict) -> torch.Tensor:
    """Per-chain (S,) DIME estimate of the entropy of the pre-tanh motion a^0, from a Diff-HySAC
    chain's ``trace`` (``DiffusionMotion.chain(..., trace=True)``):
      -log p(a^0:K) + log q(a^1:K | a^0),
      log p(a^0:K)     = log N(a^K; 0, I) + sum_k log N(a^(k-1); mu_k, sigma_k^2)      (the chain),
      log q(a^1:K | a^0) = sum_k log N(a^k; sqrt(alpha_k) a^(k-1), beta_k I)           (DDPM forward).
    Its mean is a lower bound on H(a^0): E[log p(a^0:K) - log q] = E[log pi(a^0)] + E[KL(p(a^1:K | a^0)
    || q(a^1:K | a^0))] >= -H(a^0), tight when the chain's reverse steps invert the forward process."""
    x = [t.float() for t in trace["x"]]  # a^K .. a^0
    K = len(x) - 1
    alpha_bars = motion.alpha_bars.float()
    alphas = alpha_bars / torch.cat([torch.ones(1), alpha_bars[:-1]])
    log_p = _log_normal(x[0], 0.0, 1.0)
    log_q = torch.zeros_like(log_p)
    for j in range(K):  # step k = K - j takes a^k = x[j] to a^(k-1) = x[j + 1]
        k = K - j
        log_p = log_p + _log_normal(x[j + 1], trace["mean"][j].float(), trace["std"][j].float())
        log_q = log_q + _log_normal(x[j], alphas[k - 1].sqrt() * x[j + 1], (1 - alphas[k - 1]).sqrt())
    return -(log_p - log_q)


@torch.no_grad()
def state_noise(policy, env, seed: int, samples: int) -> dict:
    """The figures above for one start state (reset(seed=seed)), sampling seeded by ``seed``."""
    name, module, args, actor = policy
    obs, _ = env.reset(seed=seed)
    points, flow = to_tensor({k: v[None] for k, v in obs.items()}, "cpu")
    torch.manual_seed(seed)
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=args.bf16):
        logits, features = actor(points, flow, cloud_geometry(points, args.num_points, args.net))
        best = int(logits[0].float().argmax())  # the policy's most probable point i*
        feature = features[0, best].expand(samples, features.shape[-1])
        motion, log_prob, trace = actor.motion.chain(feature, False, trace=True)
        every_point = actor.motion.chain(features[0], False, trace=True)[2]["mean"][-1].float()
    a0 = (trace["mean"][-1] + trace["std"][-1] * trace["z"][-1]).float().numpy()
    steps = len(trace["std"])
    return {
        "step_std": [float(s.float().mean()) for s in trace["std"]],
        "h_last": float((0.5 * np.log(2 * np.pi * np.e) + trace["std"][-1].float().log()).sum(-1).mean()),
        "h_a0": diversity.knn_entropy(a0),
        "h_motion": diversity.knn_entropy(motion.float().numpy()),
        "own_per_step": float(-log_prob.float().mean()) / steps,
        "at_clip": float((every_point.abs() >= module.X0_CLIP - 1e-4).float().mean()),
        "dime_a0": float(dime_bound(actor.motion, trace).mean()) if name == "diff_hysac" else float("nan"),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("models", nargs="+", help="--save-model files of diff_hysac or con_hysac")
    parser.add_argument("--states", type=int, default=5, help="start states (reset seeds 0..n-1)")
    parser.add_argument("--samples", type=int, default=256, help="chains sampled per state")
    a = parser.parse_args(argv)
    if a.states < 1 or a.samples < 4:
        raise ValueError(f"--states must be >= 1 and --samples >= 4, got {a.states} and {a.samples}")
    torch.set_num_threads(1)
    print(
        "| model | step std, k = K .. 1 (floor) | H_last | H(a0) kNN | DIME bound on H(a0) | H(motion) kNN "
        "| own estimate per step | last mean at clip, every point |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for path in a.models:
        policy = diversity.load_policy(path)
        name, _, args, _ = policy
        if name not in ("diff_hysac", "con_hysac"):
            raise ValueError(f"models: a diff_hysac or con_hysac model file, got {name} ({path})")
        env = gym.make(args.env_id, **env_kwargs(args))
        per_state = [state_noise(policy, env, s, a.samples) for s in range(a.states)]
        env.close()
        mean = {k: np.mean([m[k] for m in per_state], axis=0) for k in per_state[0]}
        stds = " ".join(f"{s:.3f}" for s in mean["step_std"])
        dime = f"{mean['dime_a0']:.2f}" if name == "diff_hysac" else "-"
        print(
            f"| {name} ({Path(path).parent.name}) | {stds} ({args.min_std}) | {mean['h_last']:.2f} | "
            f"{mean['h_a0']:.2f} | {dime} | {mean['h_motion']:.2f} | {mean['own_per_step']:.2f} | "
            f"{mean['at_clip']:.2f} |",
            flush=True,
        )
    print(f"\n{a.states} states x {a.samples} chains at the policy's most probable point; entropies in nats")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
