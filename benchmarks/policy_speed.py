"""Inference time per action and update time per batch of the motion policies: the Gaussian
(agents/hysac.py, agents/hacman.py), the K-step diffusion chain (agents/diff_hysac.py,
agents/hybrid_diff_td3.py) and the 1-2 step consistency model (agents/con_hysac.py,
agents/hybrid_con_td3.py). The paper's reason for Con-HySAC is speed: this measures it.

Both figures come from the agents' own code, nothing re-implemented here:
- act: ``agent.act`` on one real observation of the env (what the training loop calls every env
  step; the SAC agents run the motion policy at the chosen point only, the TD3 agents at every
  point, since HACMan's location rule needs Q of every point's motion). Fastest of ``--act-repeats``.
- update: ``agent.train`` on a short run; its ``updates_per_second`` times the update block only
  (batch sampling, critic update, actor update every ``policy_frequency`` critic updates: 1 for the
  SAC agents, 4 for the TD3 agents as HACMan, temperatures, Polyak), not the env steps.

    nice -n 10 python benchmarks/policy_speed.py                       # tiny and small, 200 + 200 points
    nice -n 10 python benchmarks/policy_speed.py --presets paper --num-points 400 --updates 10

Prints a markdown table (and the machine). Runs write TensorBoard files to a temporary folder.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import inspect
import io
import os
import tempfile

import numpy as np
import torch

from benchmarks.common import best_ms, cpu_name, in_scratch_folder, load_agent
from nonprehensile_rl.cli import native_bf16, parse_args
from nonprehensile_rl.envs import to_tensor

# (label, agent file, policy, overrides)
VARIANTS = [
    ("HySAC", "hysac", "tanh-Gaussian", {}),
    ("Diff-HySAC", "diff_hysac", "diffusion K = 5", {"diffusion_steps": 5}),
    ("Con-HySAC", "con_hysac", "consistency 1 step", {"consistency_steps": 1}),
    ("Con-HySAC", "con_hysac", "consistency 2 steps", {"consistency_steps": 2}),
    ("HACMan", "hacman", "deterministic MLP", {}),
    ("HybridDiff-TD3", "hybrid_diff_td3", "diffusion K = 5", {"diffusion_steps": 5}),
    ("HybridCon-TD3", "hybrid_con_td3", "consistency 1 step", {"consistency_steps": 1}),
    ("HybridCon-TD3", "hybrid_con_td3", "consistency 2 steps", {"consistency_steps": 2}),
]


def act_ms(agent, args, obs, repeats: int) -> float:
    """Fastest wall time (ms) of one ``agent.act`` on one observation (sampling, not deterministic)
    over ``repeats`` calls: a call of a few ms is either undisturbed or preempted, the minimum is
    the undisturbed one."""
    torch.manual_seed(0)
    actor = agent.Actor(args.net, args.num_points, **policy_kwargs(agent, args))
    points, flow = to_tensor(obs, "cpu")
    points, flow = points[None], flow[None]
    if "critic" in inspect.signature(agent.act).parameters:  # HACMan's rule: Q of every point's motion
        critic = agent.TwinCritic(args.net, args.num_points)
        rng = np.random.default_rng(0)
        call = lambda: agent.act(actor, critic, points, flow, args, rng)
    else:
        call = lambda: agent.act(actor, points, flow, args, deterministic=False)
    return best_ms(call, repeats, warmup=3)


def policy_kwargs(agent, args) -> dict:
    """The Actor's policy arguments of each file (its constructor takes them positionally after N)."""
    if hasattr(args, "diffusion_steps"):
        return {"diffusion_steps": args.diffusion_steps}
    if hasattr(args, "consistency_steps"):
        return {"consistency_steps": args.consistency_steps}
    return {}


def update_ms(agent, args, updates: int) -> tuple[float, int]:
    """ms per update of a short ``agent.train`` run (the agent's own timer of its update block)."""
    run = dataclasses.replace(
        args,
        # the buffer skips each episode's reset step: 2 batches of env steps hold at least one batch
        learning_starts=2 * args.batch_size,
        total_timesteps=2 * args.batch_size + int(np.ceil(updates / args.utd)),
        eval_every=0,
        eval_episodes=1,
        log_every=10**9,
        buffer_size=10_000,
    )
    out = agent.train(run)
    return 1e3 / out["updates_per_second"], len(out["losses"])


def alternate_update_ms(
    agent_name: str, variants: dict, updates: int, rounds: int, threads: int = 1
) -> dict[str, float]:
    """{label: ms per update} of one agent's own training loop (``--preset cpu`` in float32,
    ``updates`` updates a run) under each of ``variants`` ({label: fn(agent module) -> context
    manager that puts the variant in place and takes it out}), timed alternately for ``rounds``
    rounds and the fastest run kept, so that the variants' ratio is read on one machine state. The
    runs write to a scratch folder and print nothing."""
    agent = load_agent(agent_name)
    args = parse_args(agent.Args, ["--preset", "cpu", "--no-bf16", "--torch-threads", str(threads)])
    times: dict[str, list[float]] = {label: [] for label in variants}
    for _ in range(rounds):
        for label, variant in variants.items():
            with (
                variant(agent),
                in_scratch_folder(),
                contextlib.redirect_stdout(io.StringIO()),
                contextlib.redirect_stderr(io.StringIO()),
            ):
                times[label].append(update_ms(agent, args, updates)[0])
    return {label: float(np.min(t)) for label, t in times.items()}


def main():
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--presets", nargs="+", default=["tiny", "small"])
    parser.add_argument("--num-points", type=int, default=200, help="object points (and as many background)")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--updates", type=int, default=40, help="timed updates per variant and preset")
    parser.add_argument("--act-repeats", type=int, default=50)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the CPU setting uses 1)")
    parser.add_argument(
        "--bf16",
        action=argparse.BooleanOptionalAction,
        default=native_bf16(),
        help="as the CPU preset: on where the CPU computes bf16 natively",
    )
    parser.add_argument("--variants", nargs="+", default=None, help="agent files to include (default: all)")
    parser.add_argument(
        "--rounds",
        type=int,
        default=2,
        help="measure every variant this many times, interleaved; keep the fastest",
    )
    a = parser.parse_args()
    torch.set_num_threads(a.threads)
    import gymnasium as gym

    import nonprehensile_gym  # noqa: F401

    env = gym.make("PoseAlignCubePlanar-v0", num_points=a.num_points, camera_resolution=64)
    obs, _ = env.reset(seed=0)
    env.close()
    workdir = tempfile.mkdtemp(prefix="policy_speed_")
    cwd = os.getcwd()
    os.chdir(workdir)  # the short runs' TensorBoard folders
    try:
        # rounds interleave the variants, and the fastest of each is kept: on a shared machine the
        # minimum is the figure least disturbed by the other processes
        best: dict = {}
        for r in range(a.rounds):
            for net in a.presets:
                for label, name, policy, overrides in VARIANTS:
                    if a.variants and name not in a.variants:
                        continue
                    agent = load_agent(name)
                    args = dataclasses.replace(
                        agent.Args(),
                        env_id="PoseAlignCubePlanar-v0",
                        net=net,
                        num_points=a.num_points,
                        camera_resolution=64,
                        batch_size=a.batch_size,
                        utd=1.0,
                        torch_threads=a.threads,
                        bf16=a.bf16,
                        cuda=False,
                        **overrides,
                    )
                    t_act = act_ms(agent, args, obs, a.act_repeats)
                    t_update, n = update_ms(agent, args, a.updates)
                    key = (label, policy, net)
                    old = best.get(key, (np.inf, np.inf, args.policy_frequency))
                    best[key] = (min(old[0], t_act), min(old[1], t_update), args.policy_frequency)
                    print(f"round {r + 1}: {label} ({policy}), {net}: act {t_act:.1f} ms, update {t_update:.0f} ms"
                          f" ({n} updates)", flush=True)  # fmt: skip
        rows = [(*key, *value) for key, value in best.items()]
    finally:
        os.chdir(cwd)
    print(
        f"\n{cpu_name()}, {os.cpu_count()} cores, torch {torch.__version__}, {a.threads} thread(s), bf16 {a.bf16}; "
        f"{a.num_points} + {a.num_points} points, batch {a.batch_size}; act: one observation, fastest of "
        f"{a.act_repeats} calls; update: mean over {a.updates} updates of a short run; fastest of {a.rounds} rounds; "
        f"load average {os.getloadavg()[0]:.1f}\n"
    )
    print("| agent | motion policy | net | act (ms / action) | update (ms / batch) | actor update every |")
    print("|---|---|---|---|---|---|")
    for label, policy, net, t_act, t_update, freq in rows:
        print(f"| {label} | {policy} | {net} | {t_act:.1f} | {t_update:.0f} | {freq} |")


if __name__ == "__main__":
    main()
