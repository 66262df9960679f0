"""Gradient updates per second of the reference agents, per network preset and point count.

One "update" is what the training loop does per gradient step: a batch from the replay buffer,
a critic update (target maps on s', critic loss on s) and the actor update at the agent's policy
frequency (HACMan: every 4th; HySAC: every one, with the temperatures). Measured inside the agents'
own train() (its "updates_per_second", the figure it logs). Prints a table.

    python benchmarks/agent_speed.py                         # every preset, 200 and 400 points
    python benchmarks/agent_speed.py --nets tiny small --points 200 --threads 1 2 --updates 40
    python benchmarks/agent_speed.py --cuda --nets paper --points 400 --updates 200   # on a GPU
    # the steady rate on both cores, bf16, an actor update every other step, start-up excluded
    # (on an otherwise idle machine)
    python benchmarks/agent_speed.py --threads 2 --precision bf16 --policy-frequency 2 --steady

``--steady`` times every configuration twice, with N and 2N updates, and reports
N / (t(2N) - t(N)): the steady-state rate, without the first updates' allocation and autograd set-up.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import itertools

import torch

from benchmarks.common import in_scratch_folder, load_agent
from nonprehensile_rl.pointnet import Backbone


def updates_per_second(
    agent,
    net: str,
    n: int,
    batch: int,
    cuda: bool,
    updates: int,
    threads: int,
    bf16: bool,
    policy_frequency: int | None = None,
) -> float:
    """The agent's own training loop on the cube task: 2 ``batch`` warm-up steps, then 4 env steps with
    ``updates / 4`` gradient updates each; train() times the updates alone (sampling included)."""
    args = dataclasses.replace(
        agent.Args(),
        env_id="PoseAlignCubePlanar-v0",
        net=net,
        num_points=n,
        batch_size=batch,
        learning_starts=2 * batch,
        total_timesteps=2 * batch + 4,
        utd=updates / 4,
        eval_every=0,
        eval_episodes=1,
        cuda=cuda,
        torch_threads=threads,
        bf16=bf16,
        policy_frequency=policy_frequency or agent.Args().policy_frequency,
    )
    with in_scratch_folder():  # not in the project's runs/
        return agent.train(args)["updates_per_second"]


def steady_updates_per_second(agent, updates: int, **kwargs) -> float:
    """N / (t(2N) - t(N)) updates/s: the start-up cost, the same in both runs, cancels."""
    t1 = updates / updates_per_second(agent, updates=updates, **kwargs)
    t2 = 2 * updates / updates_per_second(agent, updates=2 * updates, **kwargs)
    return updates / max(t2 - t1, 1e-9)


def main():
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--agents", nargs="+", default=["hacman", "hysac"])
    parser.add_argument("--nets", nargs="+", default=["tiny", "small", "paper"])
    parser.add_argument(
        "--points", nargs="+", type=int, default=[200, 400], help="object points (as many background)"
    )
    parser.add_argument("--threads", nargs="+", type=int, default=[torch.get_num_threads()])
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument(
        "--updates", type=int, default=40, help="timed updates per configuration (paper: a quarter)"
    )
    parser.add_argument("--cuda", action="store_true", help="on the GPU (the agents' --cuda)")
    parser.add_argument("--precision", nargs="+", default=["fp32", "bf16"], choices=["fp32", "bf16"])
    parser.add_argument(
        "--policy-frequency",
        type=int,
        default=None,
        help="actor update every k-th critic update (default: each agent's own, HACMan 4, HySAC 1)",
    )
    parser.add_argument(
        "--steady", action="store_true", help="exclude start-up: time N and 2N updates, report the difference"
    )
    a = parser.parse_args()
    if a.policy_frequency is not None and a.policy_frequency < 1:
        parser.error(f"--policy-frequency must be >= 1, got {a.policy_frequency}")
    agents = {name: load_agent(name) for name in a.agents}
    print(
        f"{'cuda' if a.cuda and torch.cuda.is_available() else 'cpu'}, batch {a.batch_size}, torch {torch.__version__}"
    )
    timing = "steady state" if a.steady else "start-up included"
    print(f"policy frequency {a.policy_frequency or 'per agent'}, {timing}")
    print(
        "| agent | net | points (object + background) | threads | precision | parameters per backbone | updates/s |"
    )
    print("|---|---|---|---|---|---|---|")
    configs = itertools.product(a.threads, a.precision, agents.items(), a.nets, a.points)
    for threads, precision, (name, agent), net, n in configs:
        params = sum(p.numel() for p in Backbone(net, n).parameters())
        k = max(4, a.updates // 4) if net == "paper" and not a.cuda else a.updates
        kwargs = {
            "net": net,
            "n": n,
            "batch": a.batch_size,
            "cuda": a.cuda,
            "threads": threads,
            "bf16": precision == "bf16",
            "policy_frequency": a.policy_frequency,
        }
        with contextlib.redirect_stdout(io.StringIO()):  # the agent's own prints
            if a.steady:
                ups = steady_updates_per_second(agent, k, **kwargs)
            else:
                ups = updates_per_second(agent, updates=k, **kwargs)
        row = f"| {name} | {net} | {n} + {n} | {threads} | {precision} | {params / 1e6:.2f} M | {ups:.2f} |"
        print(row, flush=True)


if __name__ == "__main__":
    main()
