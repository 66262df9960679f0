"""How diverse are the learned hybrid policies? The paper's Fig. 2 claim, made quantitative.

The paper argues that a diffusion (or consistency) motion policy represents several ways of
solving a state where a Gaussian one commits to one. This experiment measures it on trained
HySAC, Diff-HySAC and Con-HySAC models (``--save-model`` files of ``agents/hysac.py``,
``agents/diff_hysac.py``, ``agents/con_hysac.py``; the agent is the one the file's name starts with).

From ``--states`` fixed start states (``env.reset(seed=s)`` for s = 0, 1, ...; the model's own
env id and point count):

- **where** (the location policy): the exact entropy H(pi_loc) in nats of the softmax over
  the object points and its effective number of points exp(H), and from ``--samples``
  sampled actions the number of distinct points chosen and the mean pairwise distance (m)
  of the chosen contact points;
- **how** (the motion policy at the policy's most probable point): ``--samples`` motions
  pi_m(. | s, i*) in [-1, 1]^3, their mean pairwise distance, and the number of modes found
  by mean shift with a Gaussian kernel of bandwidth ``--bandwidth`` (action units; the
  converged points within half a bandwidth of each other are one mode, and a mode counts
  when it holds >= ``--min-share`` of the samples). A tanh-Gaussian has one mode by
  construction unless it saturates at the box's faces;
- **joint motion spread**: the mean pairwise distance of the motions of the sampled
  (location, motion) pairs.
- **the motion's entropy at i***, two ways: the policy's own estimate -mean log pi of its
  samples (exact for HySAC's tanh-Gaussian; for a chain the log-likelihood of the sampled path,
  summed over the steps, which steps whose noise later steps erase can inflate) and a
  density-free Kozachenko-Leonenko kNN estimate from the same samples (``knn_entropy``). Where
  the two agree the estimate the temperature is tuned on measures the motion; where the chain's
  is larger, it does not.

Over ``--rollouts`` seeded rollouts from one fixed start and goal (``reset(seed=--rollout-seed)``
each time; the policy's sampling seeded per rollout with ``torch.manual_seed(r)``), each poke
is called a **flip** when the object's up direction (world +z in the object frame, which names
the resting face) turned by more than 20 deg (the face-change rule of
``benchmarks/primitive.py``), else a **push**. Reported: the success rate, the number of
distinct push/flip sequences among the successful rollouts, and the number of distinct
sequences of contact regions (each poke's contact point named by the octant of the object's
own frame it lies in), which separates pushes from different sides.

    python experiments/diversity.py runs/PoseAlignCubePlanar-v0__hysac__1__*/hysac.cleanrl_model \\
        runs/PoseAlignCubePlanar-v0__diff_hysac__1__*/diff_hysac.cleanrl_model --json runs/diversity.json

Stochastic actions come from the agents' own ``act(..., deterministic=False)``; the motion at a
fixed point from each actor's sampler (the only place the experiment knows the three actors).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

import nonprehensile_gym  # noqa: F401  (registers the env ids)
from nonprehensile_gym.geometry import FACE_CHANGE_ANGLE, rotation_matrix, tilt_angle
from nonprehensile_rl import models
from nonprehensile_rl.envs import env_kwargs, to_tensor
from nonprehensile_rl.pointnet import cloud_geometry

AGENTS = ("hysac", "diff_hysac", "con_hysac")


def load_agent(name: str):
    """The module ``agents.<name>``, one of the three max-entropy agents this experiment knows."""
    return models.load_agent(name, allowed=AGENTS)


def load_policy(path: str | Path):
    """(agent name, agent module, Args, actor in eval mode) of a ``--save-model`` file."""
    model = models.load_model(path, AGENTS, threads=False)
    return model.name, model.module, model.args, model.actor


@torch.no_grad()
def actor_outputs(module, args, actor, points, flow) -> tuple:
    """The actor's outputs for points (B, 2N, 3) and flow (B, 2N, 3): out[0] the (B, N) location
    logits, then HySAC's per-point (mean, log_std) or the chains' per-point features."""
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=args.bf16):
        return actor(points, flow, cloud_geometry(points, args.num_points, args.net))


@torch.no_grad()
def motions_at(name: str, module, args, actor, out: tuple, location: int, samples: int):
    """``samples`` motions (samples, 3) from pi_m(. | s, location) for one state, given the
    actor's outputs ``out`` for it (``actor_outputs``, batch 1), and the policy's own log-density
    of each (samples,): HySAC's exact tanh-Gaussian log pi_m(a); the chains' log-likelihood of the
    sampled path (the full sum over the steps, not the agents' / K)."""
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=args.bf16):
        if name == "hysac":
            mean, log_std = out[1][0, location].float(), out[2][0, location].float()
            motion, log_prob = module.sample_motion(mean.expand(samples, 3), log_std.expand(samples, 3))
        else:
            feature = out[1][0, location]
            motion, log_prob, _ = actor.motion.chain(feature.expand(samples, feature.shape[-1]), False)
    return motion.float().numpy(), log_prob.float().numpy()


def _digamma(m: int) -> float:
    """psi(m) of a positive integer: -gamma + sum_{j < m} 1 / j."""
    return -np.euler_gamma + sum(1.0 / j for j in range(1, m))


def knn_entropy(x: np.ndarray, k: int = 3) -> float:
    """Kozachenko-Leonenko estimate (nats) of the differential entropy of the density that the
    samples x (n, d) came from: psi(n) - psi(k) + log V_d + (d / n) sum_i log eps_i, with eps_i the
    distance of sample i to its k-th nearest other sample and V_d the volume of the unit d-ball. It
    needs no density, so it measures a diffusion policy's executed motions as it does a Gaussian's.
    It over-estimates near hard boundaries (uniform on [-1, 1]^3: +0.11 nats with 2000 samples, k = 3),
    so a motion saturated at the box's faces reads a little high. Distances are floored at 1e-9
    (samples that coincide)."""
    n, d = x.shape
    if not 1 <= k < n:
        raise ValueError(f"k: must be in 1..{n - 1} for {n} samples, got {k}")
    dist = np.linalg.norm(x[:, None].astype(np.float64) - x[None], axis=-1)
    np.fill_diagonal(dist, np.inf)
    eps = np.maximum(np.sort(dist, axis=1)[:, k - 1], 1e-9)
    log_ball = 0.5 * d * np.log(np.pi) - math.lgamma(0.5 * d + 1)
    return float(_digamma(n) - _digamma(k) + log_ball + d * np.log(eps).mean())


def mean_pairwise_distance(x: np.ndarray) -> float:
    """Mean Euclidean distance over all pairs of rows of x (n, d)."""
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    n = len(x)
    return float(d.sum() / (n * (n - 1))) if n > 1 else 0.0


def mean_shift_modes(x: np.ndarray, bandwidth: float, min_share: float, iters: int = 200) -> int:
    """Number of modes of the Gaussian-kernel density of x (n, d): every sample climbs by mean
    shift; converged points within bandwidth / 2 are one mode; modes holding fewer than
    min_share of the samples are not counted."""
    y = x.astype(np.float64).copy()
    for _ in range(iters):
        w = np.exp(-((y[:, None] - x[None]) ** 2).sum(-1) / (2 * bandwidth**2))
        y_new = w @ x / w.sum(1, keepdims=True)
        done = np.abs(y_new - y).max() < 1e-6
        y = y_new
        if done:
            break
    modes: list[np.ndarray] = []
    counts: list[int] = []
    for p in y:
        for j, m in enumerate(modes):
            if np.linalg.norm(p - m) < bandwidth / 2:
                counts[j] += 1
                break
        else:
            modes.append(p)
            counts.append(1)
    return int(sum(c >= min_share * len(x) for c in counts))


def poke_kind(quat_before: np.ndarray, quat_after: np.ndarray) -> str:
    """``flip`` when the resting face changed (up direction turned > 20 deg), else ``push``."""
    return "flip" if tilt_angle(quat_before, quat_after) > FACE_CHANGE_ANGLE else "push"


def contact_octant(contact: np.ndarray, pose: np.ndarray) -> str:
    """The octant ("+-+" etc.) of the object's own frame (about its origin) that a world
    contact point (3,) lies in; pose (7,) the object's position and quaternion."""
    local = rotation_matrix(pose[3:]).T @ (contact - pose[:3])
    return "".join("+" if c >= 0 else "-" for c in local)


def state_metrics(policy, env, seed: int, samples: int, bandwidth: float, min_share: float) -> dict:
    name, module, args, actor = policy
    obs, _ = env.reset(seed=seed)
    points, flow = to_tensor({k: v[None] for k, v in obs.items()}, "cpu")
    n = args.num_points
    out = actor_outputs(module, args, actor, points, flow)
    logits = out[0][0].float()
    p = torch.softmax(logits, -1)
    entropy = float(-(p * torch.log(p.clamp_min(1e-30))).sum())
    torch.manual_seed(seed)
    batch = (points.expand(samples, *points.shape[1:]), flow.expand(samples, *flow.shape[1:]))
    location, motion = module.act(actor, *batch, args, deterministic=False)
    contact = obs["points"][location, :3]
    best = int(logits.argmax())
    at_best, log_prob = motions_at(name, module, args, actor, out, best, samples)
    return {
        "location_entropy_nats": entropy,
        "location_entropy_max_nats": float(np.log(n)),
        "effective_points": float(np.exp(entropy)),
        "distinct_points": len(np.unique(location)),
        "contact_pairwise_m": mean_pairwise_distance(contact),
        "motion_modes_at_best": mean_shift_modes(at_best, bandwidth, min_share),
        "motion_pairwise_at_best": mean_pairwise_distance(at_best),
        "motion_pairwise_joint": mean_pairwise_distance(motion),
        # the entropy of the motion at i*: the policy's own estimate (exact for HySAC; for a chain the
        # path's, which later steps can make larger than the motion's) against a density-free one
        "motion_entropy_own_at_best": float(-log_prob.mean()),
        "motion_entropy_knn_at_best": knn_entropy(at_best),
    }


def rollouts(policy, env, seed: int, count: int) -> dict:
    _, module, args, actor = policy
    kinds, regions, success = [], [], []
    for r in range(count):
        torch.manual_seed(r)
        obs, info = env.reset(seed=seed)
        seq, reg, done = [], [], False
        while not done:
            points, flow = to_tensor({k: v[None] for k, v in obs.items()}, "cpu")
            location, motion = module.act(actor, points, flow, args, deterministic=False)
            before = info["object_pose"]
            reg.append(contact_octant(obs["points"][location[0], :3], before))
            obs, _, terminated, truncated, info = env.step({"location": int(location[0]), "motion": motion[0]})
            if "physics_error" not in info:
                seq.append(poke_kind(before[3:], info["object_pose"][3:]))
            done = terminated or truncated
        kinds.append("".join(k[0] for k in seq))  # e.g. "ppfp"
        regions.append(" ".join(reg))
        success.append(bool(info["is_success"]))
    ok = [i for i, s in enumerate(success) if s]
    return {
        "rollouts": count,
        "success": float(np.mean(success)),
        "distinct_kind_sequences": len({kinds[i] for i in ok}),
        "distinct_region_sequences": len({regions[i] for i in ok}),
        "flip_pokes_share": float(np.mean([c == "f" for k in kinds for c in k])) if any(kinds) else 0.0,
        "examples": sorted({kinds[i] for i in ok})[:8],
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("models", nargs="+", help="--save-model files of hysac, diff_hysac or con_hysac")
    parser.add_argument("--states", type=int, default=20, help="fixed start states (reset seeds 0..n-1)")
    parser.add_argument("--samples", type=int, default=256, help="actions sampled per state")
    parser.add_argument("--bandwidth", type=float, default=0.25, help="mean-shift kernel bandwidth (action units)")
    parser.add_argument("--min-share", type=float, default=0.05, help="smallest share of samples a mode holds")
    parser.add_argument("--rollouts", type=int, default=32, help="seeded rollouts from one start and goal")
    parser.add_argument("--rollout-seed", type=int, default=0, help="reset seed of the rollouts' start and goal")
    parser.add_argument("--json", default=None, help="also write the figures to this file")
    a = parser.parse_args(argv)
    for key in ("states", "samples", "rollouts"):
        if getattr(a, key) < 1:
            raise ValueError(f"--{key}: must be >= 1, got {getattr(a, key)}")
    if a.samples < 2:
        raise ValueError(f"--samples: must be >= 2 (pairwise distances), got {a.samples}")
    torch.set_num_threads(1)
    results = {}
    print(
        "| model | H(loc) nats (max) | eff. points | distinct points | contact spread m | motion modes "
        "| motion spread at i* | H(motion) at i*: own estimate / kNN | joint motion spread | rollout success "
        "| push/flip seqs | region seqs |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for path in a.models:
        policy = load_policy(path)
        name, _, args, _ = policy
        env = gym.make(args.env_id, **env_kwargs(args))
        per_state = [state_metrics(policy, env, s, a.samples, a.bandwidth, a.min_share) for s in range(a.states)]
        mean = {k: float(np.mean([m[k] for m in per_state])) for k in per_state[0]}
        roll = rollouts(policy, env, a.rollout_seed, a.rollouts)
        env.close()
        results[str(path)] = {"agent": name, "env_id": args.env_id, "states": mean, "rollouts": roll}
        print(
            f"| {name} ({Path(path).parent.name}) | {mean['location_entropy_nats']:.2f} "
            f"({mean['location_entropy_max_nats']:.2f}) | {mean['effective_points']:.1f} | "
            f"{mean['distinct_points']:.1f} | {mean['contact_pairwise_m']:.3f} | {mean['motion_modes_at_best']:.2f} | "
            f"{mean['motion_pairwise_at_best']:.3f} | {mean['motion_entropy_own_at_best']:.2f} / "
            f"{mean['motion_entropy_knn_at_best']:.2f} | {mean['motion_pairwise_joint']:.3f} | "
            f"{roll['success']:.2f} | {roll['distinct_kind_sequences']} | {roll['distinct_region_sequences']} |",
            flush=True,
        )
    print(
        f"\n{a.states} states x {a.samples} samples; mean shift bandwidth {a.bandwidth}, modes >= "
        f"{a.min_share:.0%} of samples; {a.rollouts} rollouts from reset(seed={a.rollout_seed})"
    )
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
