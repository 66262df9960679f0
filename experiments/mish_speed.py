"""How much faster is the chain agents' Mish (``MishFunction``) than ``nn.Mish``, alone and in updates?

The diffusion and consistency motion policies put every point of every sample through a Mish MLP K
times (the tiny preset: 256 x 200 rows of 128 per step at 200 points). On CPU, ATen's mish evaluates
exp, log1p and tanh per element, and its backward all three again; ``nonprehensile_rl.blocks``'s
MishFunction needs one exp. Both are timed in this process, alternately, so that their ratio is
read on one machine state: one activation, then whole updates of the agents' own training loop.

    python experiments/mish_speed.py                        # activation, then a Diff-HySAC update
    python experiments/mish_speed.py --agents diff_hysac con_hysac hybrid_diff_td3 --updates 16
"""

from __future__ import annotations

import argparse
import contextlib

import torch

from benchmarks.common import best_ms
from benchmarks.policy_speed import alternate_update_ms
from nonprehensile_rl.blocks import Mish


def activation_ms(fn, x: torch.Tensor, backward: bool, repeats: int) -> float:
    """Best-of-``repeats`` ms of fn(x) (and its backward with a fixed upstream gradient), after one
    untimed call; each call on a fresh leaf (a view: microseconds beside the activation's ms)."""
    g = torch.ones_like(x)

    def call():
        y = fn(x.detach().requires_grad_(backward))
        if backward:
            y.backward(g)

    return best_ms(call, repeats)


@contextlib.contextmanager
def mish(agent, cls):
    """The agent module's own name ``Mish``, the one its DiffusionMotion / ConsistencyMotion build
    their layers from (imported from nonprehensile_rl.blocks), bound to ``cls``; restored afterwards."""
    own = agent.Mish
    agent.Mish = cls
    try:
        yield
    finally:
        agent.Mish = own


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--agents", nargs="+", default=["diff_hysac"], choices=["diff_hysac", "con_hysac", "hybrid_diff_td3", "hybrid_con_td3"]
    )
    parser.add_argument("--rows", type=int, default=256 * 200, help="rows of the activation (batch x points)")
    parser.add_argument("--width", type=int, default=128)
    parser.add_argument("--updates", type=int, default=16, help="updates per timed run (0: skip the updates)")
    parser.add_argument("--rounds", type=int, default=2, help="alternating rounds of the update timing")
    parser.add_argument("--threads", type=int, default=1)
    a = parser.parse_args()
    torch.set_num_threads(a.threads)
    x = torch.randn(a.rows, a.width, generator=torch.Generator().manual_seed(0)) * 2
    print(f"one Mish on ({a.rows}, {a.width}) float32, {a.threads} thread(s), best of 5 (ms):")
    for backward in (False, True):
        ref = activation_ms(torch.nn.functional.mish, x, backward, 5)
        own = activation_ms(Mish(), x, backward, 5)
        label = "forward + backward" if backward else "forward"
        print(f"  {label}: nn.Mish {ref:.1f}, MishFunction {own:.1f} ({ref / own:.2f}x)")
    if a.updates <= 0:
        return
    print(f"\nms per update, --preset cpu in float32, {a.updates} updates a run, best of {a.rounds} alternating runs:")
    variants = {"nn.Mish": lambda agent: mish(agent, torch.nn.Mish), "MishFunction": lambda agent: mish(agent, Mish)}
    for name in a.agents:
        ref, mine = alternate_update_ms(name, variants, a.updates, a.rounds, a.threads).values()
        print(f"  {name}: nn.Mish {ref:.0f}, MishFunction {mine:.0f} ({ref / mine:.2f}x)", flush=True)


if __name__ == "__main__":
    main()
