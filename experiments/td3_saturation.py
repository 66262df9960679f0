"""Is a TD3 agent's motion actor stuck at the bounds of the action box?

A deterministic policy gradient pushes each motion axis the way Q increases. Where the actor's output
is clamped (not squashed), the gradient past the clamp is exactly zero and the axis stays there. This
reads trained HACMan, HybridDiff-TD3 and HybridCon-TD3 actors (``--save-model`` files or
``checkpoint.pt`` files of ``runs/{env}__{agent}__{seed}__*``; the agent is read from the folder
name). At every object point of ``--states`` start states (``reset(seed=s)``), with the
evaluation's deterministic actor, it reports:

- saturated: the share of motion axes with |a| >= tanh(3) = 0.995 (HybridDiff-TD3's x0 clip in tanh
  units, less 1e-4), over all points and at the critic's best point;
- start spread (the chains only): the std of the motion over ``--starts`` random chain starts a^K
  (HybridDiff-TD3) or sampler noises (HybridCon-TD3), mean over points and axes: how much the
  policy's own randomness still moves the motion; and the share of those sampled motions' axes at
  tanh(3), which is what the training loop executes;
- inward: the share of axes where the critic's dQ1/da at the deterministic motion points towards
  the centre of the box (sign(dQ1/da) != sign(a)): where the critic would pull the actor if the
  actor's own gradient let it.

``--untrained AGENT`` reads a freshly initialised actor and critic of the ``--preset cpu`` setting
(seed 1) instead of a file: where the policy starts from.

    python experiments/td3_saturation.py runs/PoseAlignCubePlanar-v0__hybrid_diff_td3__1__*/checkpoint.pt \\
        runs/PoseAlignCubePlanar-v0__hybrid_con_td3__1__*/hybrid_con_td3.cleanrl_model
    python experiments/td3_saturation.py --untrained hacman hybrid_diff_td3 hybrid_con_td3
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from benchmarks.common import build_actor, load_agent, saved_args
from nonprehensile_rl.cli import parse_args
from nonprehensile_rl.envs import env_kwargs, to_tensor
from nonprehensile_rl.pointnet import cloud_geometry

AGENTS = ("hacman", "hybrid_diff_td3", "hybrid_con_td3")
BOUND = float(np.tanh(3.0)) - 1e-4  # tanh(3) = 0.99505, less float rounding of the clamped value


def load_td3(path: str | Path):
    """((agent name, module, Args, actor, critic), env steps) of a --save-model or checkpoint file of a
    TD3 agent; env steps: the checkpoint's global_step, "end" for a final model."""
    path = Path(path)
    name = next((a for a in AGENTS if f"__{a}__" in path.parent.name or path.name.startswith(f"{a}.")), None)
    if name is None:
        raise ValueError(f"models: a file of a {' / '.join(AGENTS)} run, got {path}")
    module = load_agent(name, AGENTS)
    saved = torch.load(path, map_location="cpu", weights_only=False, mmap=True)
    args = saved_args(module, path)
    _, _, _, actor, critic = build_td3(name, module, args)
    actor.load_state_dict(saved["actor"])
    critic.load_state_dict(saved["qf"])
    return (name, module, args, actor.eval(), critic.eval()), saved.get("global_step", "end")


def build_td3(name: str, module, args, seed: int | None = None):
    """(name, module, args, actor, critic) freshly initialised as the agent file builds them
    (torch seeded with ``seed`` first, when given)."""
    if seed is not None:
        torch.manual_seed(seed)
    actor = build_actor(module, args)
    critic = module.TwinCritic(args.net, args.num_points)
    return name, module, args, actor.eval(), critic.eval()


@torch.no_grad()
def state_saturation(policy, env, seed: int, starts: int) -> dict:
    """The figures above for one start state (reset(seed=seed)); chain starts seeded by ``seed``."""
    name, _, args, actor, critic = policy
    obs, _ = env.reset(seed=seed)
    points, flow = to_tensor({k: v[None] for k, v in obs.items()}, "cpu")
    geo = cloud_geometry(points, args.num_points, args.net)
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=args.bf16):
        spread = sampled_saturated = float("nan")
        if name == "hacman":
            motion = actor(points, flow, geo)
        else:  # the chains' Actor.forward, with the backbone's features kept for the sampled starts
            feature = actor.backbone(points, flow, geo)
            motion = actor.motion.chain(feature, True)
            torch.manual_seed(seed)
            samples = actor.motion.chain(feature[0].expand(starts, *feature.shape[1:]), False).float()
            spread = float(samples.std(0).mean())
            sampled_saturated = float((samples.abs() >= BOUND).float().mean())
        best = int(critic.q1_map(critic.backbone(points, flow, geo), motion)[0].float().argmax())
    # the critic's action gradient at the actor's motion, the critic run again in float32: its bf16
    # features above, reused, move the inward share by up to 0.01
    with torch.enable_grad():
        a = motion.detach().float().requires_grad_(True)
        critic.q1_map(critic.backbone(points, flow, geo), a).sum().backward()
    inward = float((torch.sign(a.grad) != torch.sign(a.detach())).float().mean())
    motion = motion[0].float()
    return {
        "critic_inward": inward,
        "saturated_all": float((motion.abs() >= BOUND).float().mean()),
        "saturated_best": float((motion[best].abs() >= BOUND).float().mean()),
        "start_spread": spread,
        "sampled_saturated": sampled_saturated,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("models", nargs="*", help="--save-model or checkpoint.pt files of TD3 agents")
    parser.add_argument("--untrained", nargs="+", default=[], choices=AGENTS, help="freshly initialised agents")
    parser.add_argument("--states", type=int, default=5, help="start states (reset seeds 0..n-1)")
    parser.add_argument("--starts", type=int, default=32, help="random chain starts per state")
    a = parser.parse_args(argv)
    if not a.models and not a.untrained:
        parser.error("give model files, --untrained agents, or both")
    if a.states < 1 or a.starts < 2:
        raise ValueError(f"--states must be >= 1 and --starts >= 2, got {a.states} and {a.starts}")
    torch.set_num_threads(1)
    print(
        "| model | env steps | motion axes at >= tanh(3): all points | at the best point | start spread "
        "| sampled motions' axes at >= tanh(3) | dQ1/da inward |"
    )
    print("|---|---|---|---|---|---|---|")
    policies = []
    for path in a.models:
        policy, step = load_td3(path)
        policies.append((policy, f"{policy[0]} ({Path(path).parent.name})", step))
    for name in a.untrained:
        module = load_agent(name, AGENTS)
        policy = build_td3(name, module, parse_args(module.Args, ["--preset", "cpu"]), seed=1)
        policies.append((policy, f"{name} (untrained, --preset cpu, seed 1)", 0))
    for policy, label, step in policies:
        name, _, args = policy[:3]
        env = gym.make(args.env_id, **env_kwargs(args))
        per_state = [state_saturation(policy, env, s, a.starts) for s in range(a.states)]
        env.close()
        mean = {k: float(np.mean([m[k] for m in per_state])) for k in per_state[0]}
        spread = "-" if name == "hacman" else f"{mean['start_spread']:.3f}"
        sampled = "-" if name == "hacman" else f"{mean['sampled_saturated']:.2f}"
        print(
            f"| {label} | {step} | {mean['saturated_all']:.2f} | {mean['saturated_best']:.2f} | {spread} "
            f"| {sampled} | {mean['critic_inward']:.2f} |",
            flush=True,
        )
    print(f"\n{a.states} start states, every object point, the deterministic actor; {a.starts} chain starts")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
