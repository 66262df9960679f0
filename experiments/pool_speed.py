"""How much does the max-pool backward's one comparison (``pointnet.is_maximum``) save over
``sign(x - max) + 1``, alone and in updates?

The pools' backward (``MaxPool``, ``SegmentMax``) needs a 0/1 mask of the maxima to route the
gradient (split evenly among ties). ``sign(x - max) + 1`` builds it in three passes over the pooled
tensor (the tiny PointNet's (batch, 2N, 128) features: 3.3 M elements at 200 + 200 points);
``torch.ge(x, max, out=<float>)`` in one, with the same values (x >= max only where x = max). Both
are timed in this process, alternately, so that their ratio is read on one machine state: the mask
alone, a pool's forward + backward, then whole updates of the agents' own training loop (whose
losses are the same either way: tests/test_pinned_losses.py).

    python experiments/pool_speed.py                     # mask, pool, a HySAC update
    python experiments/pool_speed.py --agents hysac con_hysac --updates 16 --rounds 3
"""

from __future__ import annotations

import argparse
import contextlib

import torch

from benchmarks.common import best_ms
from benchmarks.policy_speed import alternate_update_ms
from nonprehensile_rl import pointnet


def sign_mask(x: torch.Tensor, maximum: torch.Tensor) -> torch.Tensor:
    """The earlier mask: 1 where x is the maximum (x - max = 0), else 0, in three passes."""
    return torch.sign(x - maximum) + 1


MASKS = {"sign(x - max) + 1": sign_mask, "is_maximum": pointnet.is_maximum}


@contextlib.contextmanager
def mask(fn):
    """The pools' backward with this mask (``pointnet.is_maximum`` restored afterwards)."""
    own = pointnet.is_maximum
    pointnet.is_maximum = fn
    try:
        yield
    finally:
        pointnet.is_maximum = own


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--shape", type=int, nargs=3, default=[64, 400, 128], help="the pooled tensor (batch, points, C)")
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument(
        "--agents", nargs="+", default=["hysac"],
        choices=["hacman", "hysac", "diff_hysac", "con_hysac", "hybrid_diff_td3", "hybrid_con_td3"],
    )  # fmt: skip
    parser.add_argument("--updates", type=int, default=16, help="updates per timed run (0: skip the updates)")
    parser.add_argument("--rounds", type=int, default=2, help="alternating rounds of the update timing")
    parser.add_argument("--threads", type=int, default=1)
    a = parser.parse_args()
    torch.set_num_threads(a.threads)
    gen = torch.Generator().manual_seed(0)
    x = torch.relu(torch.randn(*a.shape, generator=gen))  # a ReLU layer's output: ties at 0 included
    y = x.amax(1, keepdim=True)
    ref = sign_mask(x, y)
    for name, fn in MASKS.items():
        if not torch.equal(fn(x, y), ref):
            raise SystemExit(f"{name}: not the same mask")
    g = torch.randn(a.shape[0], a.shape[2], generator=gen)

    def pool():
        xr = x.detach().requires_grad_(True)
        pointnet.max_pool(xr, 1).backward(g)

    print(f"on {tuple(a.shape)} float32, {a.threads} thread(s), best of {a.repeats}, alternately (ms):")
    rows: dict[str, list[float]] = {f"{what}, {name}": [] for what in ("mask", "pool") for name in MASKS}
    for _ in range(2):
        for name, fn in MASKS.items():
            rows[f"mask, {name}"].append(best_ms(lambda fn=fn: fn(x, y), a.repeats))
            with mask(fn):
                rows[f"pool, {name}"].append(best_ms(pool, a.repeats))
    for what in ("mask", "pool"):
        old, new = (min(rows[f"{what}, {name}"]) for name in MASKS)
        label = "the mask alone" if what == "mask" else "MaxPool forward + backward"
        print(f"  {label}: sign(x - max) + 1 {old:.2f}, is_maximum {new:.2f} ({old / new:.2f}x)")
    if a.updates <= 0:
        return
    print(f"\nms per update, --preset cpu in float32, {a.updates} updates a run, best of {a.rounds} alternating runs:")
    variants = {name: lambda _agent, fn=fn: mask(fn) for name, fn in MASKS.items()}
    for agent_name in a.agents:
        old, new = alternate_update_ms(agent_name, variants, a.updates, a.rounds, a.threads).values()
        print(f"  {agent_name}: sign(x - max) + 1 {old:.0f}, is_maximum {new:.0f} ({old / new:.2f}x)", flush=True)


if __name__ == "__main__":
    main()
