"""How much faster is the agents' fast network path than HACMan's structure as written?

Absolute update rates measured on one shared machine do not carry to another (nor to the same
machine at another time), so this experiment measures the ratio instead: both paths timed in one
process, alternating, on the same batches of real observations:

- **as written**: every backbone call computes its own geometry (farthest-point sampling, ball
  query, kNN) and runs the set-abstraction MLPs on a padded (centres, 64) neighbour grid with a
  validity mask (``cloud_geometry(..., ragged=False)``), the last propagation layer on every row
  of the cloud; the actor loss back-propagates through the critic's backbone too (plain autograd, as
  TD3 code does before the critic's gradients are zeroed);
- **fast**: ``agents/hacman.py``'s own training step: geometry once per batch for s and s',
  shared by all four backbones, ragged neighbourhoods (only the real neighbours), the last layer
  on the needed rows only (the stored location in the critic loss), the critic backbone under
  ``no_grad`` in the actor update.

One update: HACMan's critic update (target actor and target critic on s', twin critic at the
stored location) and, every ``--policy-frequency``-th update (default 2), the actor
update; the optimiser steps included, the replay sampling not (the same for both). Both paths use
the agent's own modules, losses and optimisers. The fast update is ``agents/hacman.py``'s train()
step written out again (the agent keeps it inline, CleanRL style, so there is nothing to call);
the tests prove the two network paths' outputs and gradients equal (tests/test_pointnet.py), and
that both updates here leave the same losses and weights (tests/test_benchmarks.py).

    python experiments/network_speed.py                                   # tiny and small, 200 points
    python experiments/network_speed.py --nets paper --points 400 --updates 2 --repeats 2
    python experiments/network_speed.py --precision bf16 --threads 2      # on a CPU with native bf16

Prints per configuration the median CPU ms per update of each path over ``--repeats`` alternations
and their ratio (as written / fast), with the spread of the per-repeat ratios; the floating-point
operations of the matrix products per update (``torch.utils.flop_counter``, averaged over one
policy-frequency cycle) and the rate the fast path reaches with them, beside this core's rate on a
plain matrix product of the first set-abstraction layer's shape: how much of an update is
arithmetic the network needs and how much is overhead.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.flop_counter import FlopCounterMode

import nonprehensile_gym  # noqa: F401  (registers the env ids)
from agents import hacman
from nonprehensile_rl.pointnet import cloud_geometry


def real_batch(env_id: str, num_points: int, batch: int, seed: int):
    """``batch`` observations of ``env_id`` (reset seeds seed..seed+batch-1), as the agent reads them:
    points, flow (B, 2N, 3) float32, plus a location (B,) int64 and a motion (B, 3) in [-1, 1]."""
    env = gym.make(env_id, num_points=num_points)
    obs = [env.reset(seed=seed + i)[0] for i in range(batch)]
    env.close()
    points = torch.from_numpy(np.stack([o["points"] for o in obs]).astype(np.float32))
    flow = torch.from_numpy(np.stack([o["goal_flow"] for o in obs]).astype(np.float32))
    rng = np.random.default_rng(seed)
    location = torch.from_numpy(rng.integers(0, num_points, batch))
    motion = torch.from_numpy(rng.uniform(-1, 1, (batch, 3)).astype(np.float32))
    return points, flow, location, motion


class Learner:
    """HACMan's four networks and two optimisers (the agent's own classes and learning rates)."""

    def __init__(self, net: str, num_points: int, seed: int):
        torch.manual_seed(seed)
        a = hacman.Args()
        self.actor, self.actor_target = hacman.Actor(net, num_points), hacman.Actor(net, num_points)
        self.qf, self.qf_target = hacman.TwinCritic(net, num_points), hacman.TwinCritic(net, num_points)
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.qf_target.load_state_dict(self.qf.state_dict())
        self.q_optimizer = torch.optim.Adam(self.qf.parameters(), lr=a.q_lr)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=a.policy_lr)
        self.args, self.net, self.num_points = a, net, num_points

    def update(self, batch, next_batch, actor_step: bool, fast: bool, amp) -> tuple[float, float | None]:
        """One critic update and, when ``actor_step``, one actor update, by either path.
        Returns (critic loss, actor loss or None), the same for both paths to float32 rounding."""
        a, N, net = self.args, self.num_points, self.net
        points, flow, location, motion = batch
        next_points, next_flow = next_batch[:2]
        reward, terminated = torch.full((len(points),), -1.0), torch.zeros(len(points))
        geo = cloud_geometry(points, N, net) if fast else None
        next_geo = cloud_geometry(next_points, N, net) if fast else None  # None: each call its own, padded
        with torch.no_grad(), amp():
            next_motion = hacman.smoothed_target_motion(
                self.actor_target(next_points, next_flow, next_geo), a.policy_noise, a.noise_clip
            )
            q1n, q2n = self.qf_target.heads(self.qf_target.backbone(next_points, next_flow, next_geo), next_motion)
            target = hacman.td_target(reward, terminated, torch.min(q1n, q2n), a.gamma, a.temperature)
        with amp():
            if fast:  # the last propagation layer on the stored location's row only
                feature = self.qf.backbone(points, flow, geo, rows=location[:, None])[:, 0]
            else:  # every row, then the stored location's
                feature = self.qf.backbone(points, flow)[torch.arange(len(points)), location]
            q1, q2 = self.qf.heads(feature, motion)
        loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
        self.q_optimizer.zero_grad()
        loss.backward()
        self.q_optimizer.step()
        if not actor_step:
            return loss.item(), None
        with amp():
            if fast:
                with torch.no_grad():  # the critic backbone does not depend on the actor
                    q_feature = self.qf.backbone(points, flow, geo)
            else:
                q_feature = self.qf.backbone(points, flow)
            q1_pi = self.qf.q1_map(q_feature, self.actor(points, flow, geo))
        actor_loss, _ = hacman.hacman_actor_loss(q1_pi, a.temperature, a.location_weight_grad)
        self.actor_optimizer.zero_grad()
        if fast:
            actor_loss.backward(inputs=list(self.actor.parameters()))
        else:
            actor_loss.backward()  # plain autograd: into the critic's weights as well
        self.actor_optimizer.step()
        return loss.item(), actor_loss.item()


def time_updates(learner, batches, updates: int, policy_frequency: int, fast: bool, amp) -> float:
    """CPU seconds per update over ``updates`` updates (after one untimed warm-up update): the CPU time
    of this process, all its threads (``time.process_time``). On a shared machine (e.g. beside
    learning runs) wall time measures the neighbours as much as the code; CPU time does not
    (with one thread it is the wall time the update would take on an idle core)."""
    learner.update(batches[0], batches[1], True, fast, amp)
    t0 = time.process_time()
    for k in range(updates):
        b = batches[k % len(batches)]
        learner.update(b, batches[(k + 1) % len(batches)], (k + 1) % policy_frequency == 0, fast, amp)
    return (time.process_time() - t0) / updates


def flops_per_update(learner, batches, policy_frequency: int, fast: bool, amp) -> float:
    """Floating-point operations of the matrix products (matmul, addmm, bmm, ...) per update, averaged
    over one cycle of ``policy_frequency`` updates whose last has the actor step."""
    counter = FlopCounterMode(display=False)
    with counter:
        for k in range(policy_frequency):
            b, b_next = batches[k % len(batches)], batches[(k + 1) % len(batches)]
            learner.update(b, b_next, k == policy_frequency - 1, fast, amp)
    return counter.get_total_flops() / policy_frequency


def matmul_rate() -> float:
    """FLOP/s of this process on one (191000, 64) @ (64, 128) float32 product, CPU time: the shape of the
    paper net's first set-abstraction layers on the ragged edges of 64 clouds of 400 + 400 points."""
    a, w = torch.randn(191_000, 64), torch.randn(64, 128)
    a @ w
    t0 = time.process_time()
    for _ in range(5):
        a @ w
    return 5 * 2 * a.shape[0] * a.shape[1] * w.shape[1] / (time.process_time() - t0)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--nets", nargs="+", default=["tiny", "small"], choices=["small", "paper", "tiny"])
    parser.add_argument("--points", nargs="+", type=int, default=[200], help="object points (as many background)")
    parser.add_argument("--env-id", default="PoseAlignPlanar-v0", help="where the observations come from")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--updates", type=int, default=8, help="timed updates per path and repeat")
    parser.add_argument("--repeats", type=int, default=3, help="alternations of the two paths")
    parser.add_argument("--policy-frequency", type=int, default=2, help="actor update every k-th update")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--precision", default="fp32", choices=["fp32", "bf16"])
    parser.add_argument("--seed", type=int, default=0)
    a = parser.parse_args()
    for name in ("updates", "repeats", "policy_frequency", "threads", "batch_size"):
        if getattr(a, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(a, name)}")
    torch.set_num_threads(a.threads)

    def amp():
        if a.precision == "bf16":
            return torch.autocast("cpu", dtype=torch.bfloat16)
        return contextlib.nullcontext()

    print(
        f"cpu, {a.threads} thread(s), {a.precision}, batch {a.batch_size}, actor every "
        f"{a.policy_frequency}, {a.updates} updates x {a.repeats} repeats per path, torch {torch.__version__}, "
        f"observations of {a.env_id}"
    )
    print(f"this core's rate on a plain matrix product: {matmul_rate() / 1e9:.0f} GFLOP/s (float32)")
    print(
        "| net | points | as written, CPU ms/update | fast, CPU ms/update | ratio (median) | ratio range "
        "| GFLOP/update as written | GFLOP/update fast | fast GFLOP/s |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for n in a.points:
        batches = [real_batch(a.env_id, n, a.batch_size, a.seed + 1000 * i) for i in range(2)]
        for net in a.nets:
            learner = Learner(net, n, a.seed)
            plain, fast, ratios = [], [], []
            for _ in range(a.repeats):  # alternate, so that the machine's drift hits both paths alike
                plain.append(time_updates(learner, batches, a.updates, a.policy_frequency, False, amp))
                fast.append(time_updates(learner, batches, a.updates, a.policy_frequency, True, amp))
                ratios.append(plain[-1] / fast[-1])
            flops = [flops_per_update(learner, batches, a.policy_frequency, f, amp) for f in (False, True)]
            print(
                f"| {net} | {n} + {n} | {1e3 * statistics.median(plain):.0f} | {1e3 * statistics.median(fast):.0f} "
                f"| {statistics.median(ratios):.1f}x | {min(ratios):.1f}-{max(ratios):.1f}x "
                f"| {flops[0] / 1e9:.2f} | {flops[1] / 1e9:.2f} | {flops[1] / statistics.median(fast) / 1e9:.0f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
