"""Where an agent's gradient update spends its time, operator by operator, against this core's
matrix-product rate on the update's own shapes.

An update is what ``agent.train`` times (``Run.updates``: batch sampling, the target maps, the
critic update, the actor update at the agent's policy frequency, temperatures, Polyak): this
script runs a short ``--preset cpu`` training run of the agent's own code, marks every update with
a ``torch.profiler.record_function`` and keeps the operators inside the marks only (the env steps,
the exploration and the evaluation are left out). Per agent and precision it reports

- the share of the update's CPU time per kind of work, from each operator's self time:
  ``matmul`` (mm, addmm, bmm and oneDNN's matmuls), ``copy`` (gathers, concatenations, casts,
  index_select and its backward index_add), ``elementwise`` (activations, arithmetic, comparisons
  and their backward kernels), ``reduction`` (max pools, sums, softmax, losses), ``optimizer``
  (everything under Adam's step and Polyak's in-place updates), ``other ops``, and ``python``:
  the update's time that no operator accounts for (the interpreter, autograd's bookkeeping,
  the dispatcher between kernels);
- the GFLOP per update of its matrix products (2 m k n per product, every product the update runs, averaged over one
  policy-frequency cycle), the rate the update reaches with them (GFLOP over the whole update's
  time) and in its matrix products alone (GFLOP over their self time);
- ``gemm``: this core's rate on exactly the update's products: every (m, k, n) and dtype that the
  profile saw, each timed alone as ``torch.mm`` (fastest of several calls), weighted by how
  often the update runs it: what the matrix products would take if they ran as fast as a lone
  product of the same shape.

    nice -n 10 python benchmarks/update_profile.py                     # every point-cloud agent, fp32 and bf16
    nice -n 10 python benchmarks/update_profile.py --agents hacman --precision bf16 --top 25

``--top K`` prints the K operators with the most self time per agent (the operator table of
docs/design.md). Figures are CPU time of one thread on a shared machine: read ratios, not
absolute times, unless the machine was otherwise idle.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import time
from collections import defaultdict

import numpy as np
import torch
from torch.profiler import ProfilerActivity, profile, record_function
from torch.utils._python_dispatch import TorchDispatchMode

from benchmarks.common import HYBRID_AGENTS, cpu_name, in_scratch_folder, load_agent
from nonprehensile_rl import run as run_module
from nonprehensile_rl.cli import parse_args

MATMUL = {"aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm", "aten::_mkldnn_matmul", "mkldnn::_linear_pointwise",
          "aten::mkldnn_linear", "aten::_addmm_activation", "mkldnn::_linear_pointwise"}  # fmt: skip
COPY = {"aten::copy_", "aten::cat", "aten::index_select", "aten::index_add_", "aten::gather", "aten::index",
        "aten::index_put_", "aten::_index_put_impl_", "aten::scatter_add_", "aten::clone", "aten::contiguous",
        "aten::_to_copy", "aten::to", "aten::stack", "aten::fill_", "aten::zero_", "aten::zeros", "aten::empty",
        "aten::empty_like", "aten::zeros_like", "aten::full", "aten::new_zeros", "aten::empty_strided",
        "aten::narrow_copy", "aten::embedding_dense_backward", "aten::select_backward", "aten::slice_backward",
        "aten::where"}  # fmt: skip
REDUCTION = {"aten::amax", "aten::max", "aten::sum", "aten::mean", "aten::_softmax", "aten::_log_softmax",
             "aten::_softmax_backward_data", "aten::_log_softmax_backward_data", "aten::mse_loss",
             "aten::mse_loss_backward", "aten::min", "aten::argmax", "aten::norm", "aten::linalg_vector_norm",
             "aten::scatter_reduce", "aten::cumsum", "aten::prod", "aten::logsumexp"}  # fmt: skip
ELEMENTWISE = {"aten::add", "aten::add_", "aten::mul", "aten::mul_", "aten::div", "aten::div_", "aten::sub",
               "aten::sub_", "aten::rsub", "aten::relu", "aten::relu_", "aten::threshold_backward", "aten::tanh",
               "aten::tanh_backward", "aten::exp", "aten::log", "aten::pow", "aten::sigmoid", "aten::clamp",
               "aten::clamp_min", "aten::clamp_max", "aten::ge", "aten::le", "aten::lt", "aten::gt", "aten::eq",
               "aten::addcmul", "aten::addcmul_", "aten::addcdiv_", "aten::sqrt", "aten::neg", "aten::square",
               "aten::minimum", "aten::maximum", "aten::sin", "aten::cos", "aten::lerp_", "aten::reciprocal",
               "aten::sigmoid_backward", "aten::randn_like", "aten::normal_", "aten::randn", "aten::abs",
               "aten::sign", "aten::log1p", "aten::exp_", "aten::masked_fill", "aten::ne", "aten::bitwise_not",
               "aten::mish", "aten::mish_backward", "aten::softplus", "aten::clamp_min_", "aten::sqrt_",
               "aten::neg_", "aten::_foreach_mul_", "aten::_foreach_add_", "aten::_foreach_lerp_"}  # fmt: skip
CATEGORIES = ("matmul", "copy", "elementwise", "reduction", "optimizer", "other ops", "python")


def category(name: str, under_optimizer: bool) -> str:
    if under_optimizer:
        return "optimizer"
    for kind, names in (("matmul", MATMUL), ("copy", COPY), ("reduction", REDUCTION), ("elementwise", ELEMENTWISE)):
        if name in names:
            return kind
    return "other ops"


@contextlib.contextmanager
def marked_updates():
    """Every update of ``Run.updates`` inside a ``record_function("update")`` (the agent is unchanged)."""
    original = run_module.Run.updates

    def updates(self):
        gen = original(self)
        while True:
            with record_function("update"):
                try:
                    n = next(gen)
                except StopIteration:
                    return
                yield n

    run_module.Run.updates = updates
    try:
        yield
    finally:
        run_module.Run.updates = original


class MatmulShapes(TorchDispatchMode):
    """Counts every matrix product (ATen's mm, addmm, bmm, baddbmm and oneDNN's linear) by
    (kind, batch, m, k, n, dtype, a transposed, b transposed), the second operand as (k, n)."""

    def __init__(self, shapes: dict):
        super().__init__()
        self.shapes = shapes

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        packet = getattr(func, "overloadpacket", None)
        key = None
        if packet in (torch.ops.aten.mm, torch.ops.aten.addmm, torch.ops.aten.bmm, torch.ops.aten.baddbmm):
            a, b = args[-2:] if packet in (torch.ops.aten.mm, torch.ops.aten.bmm) else args[1:3]
            batch = a.shape[0] if a.dim() == 3 else 1
            (m, k), n = a.shape[-2:], b.shape[-1]
            key = ("aten", batch, m, k, n, a.dtype, a.stride(-2) == 1 and k > 1, b.stride(-2) == 1 and n > 1)
        elif packet is torch.ops.mkldnn._linear_pointwise:
            x, w = args[:2]  # x (m, k) @ w (n, k)^T
            (m, k), n = x.shape, w.shape[0]
            b = w.t()  # (k, n)
            key = ("onednn", 1, m, k, n, x.dtype, x.stride(0) == 1 and k > 1, b.stride(0) == 1 and n > 1)
        if key is not None:
            self.shapes[key] = self.shapes.get(key, 0) + 1
        return func(*args, **(kwargs or {}))


def matmul_flop(shapes: dict) -> float:
    """2 batch m k n summed over the products of ``shapes`` (MatmulShapes's counts)."""
    return sum(2 * batch * m * k * n * count for (_, batch, m, k, n, *_), count in shapes.items())


@contextlib.contextmanager
def counted_updates(shapes: dict):
    """Every matrix product's shape into ``shapes``, during the updates only."""
    original = run_module.Run.updates

    def updates(self):
        for n in original(self):
            with MatmulShapes(shapes):
                yield n

    run_module.Run.updates = updates
    try:
        yield
    finally:
        run_module.Run.updates = original


def short_run_args(agent, precision: str, updates: int, extra: list[str]):
    """--preset cpu, the agent's own defaults, a run that makes ``updates`` updates after two
    batches of env steps (updates_per_second times the updates alone)."""
    args = parse_args(agent.Args, ["--preset", "cpu", "--bf16" if precision == "bf16" else "--no-bf16", *extra])
    return dataclasses.replace(args, learning_starts=2 * args.batch_size, total_timesteps=2 * args.batch_size + 4,
                               utd=updates / 4, eval_every=0, eval_episodes=1, log_every=10**9, buffer_size=10_000,
                               cuda=False)  # fmt: skip


def quiet_train(agent, args) -> dict:
    with in_scratch_folder(), contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return agent.train(args)


def profile_agent(name: str, precision: str, updates: int, extra: list[str] = ()) -> dict:
    """The operator profile (of the fastest policy-frequency cycle), FLOPs and matrix-product shapes
    of ``updates`` updates."""
    agent = load_agent(name)
    pf = short_run_args(agent, precision, updates, list(extra)).policy_frequency
    updates = -(-updates // pf) * pf  # whole policy-frequency cycles: the FLOPs of an average update
    shapes: dict = {}
    with counted_updates(shapes):
        quiet_train(agent, short_run_args(agent, precision, updates, list(extra)))
    flop = matmul_flop(shapes) / updates
    # without record_shapes: recording them makes the profiler's own allocations interleave with the
    # update's, and every large float32 block a page fault (the op times 3-5x what they are)
    with marked_updates(), profile(activities=[ProfilerActivity.CPU]) as prof:
        quiet_train(agent, short_run_args(agent, precision, updates, list(extra)))
    events = prof.events()
    marks = [e for e in events if e.name == "update" and e.cpu_children]  # not the generator's end
    # on a shared machine some updates are preempted: keep the fastest policy-frequency cycle
    cycles = [marks[i : i + pf] for i in range(0, len(marks) - pf + 1, pf)]
    kept = min(cycles, key=lambda c: sum(e.cpu_time_total for e in c))
    kept_ids = {id(e) for e in kept}
    total_us = sum(e.cpu_time_total for e in kept)
    by_category: dict[str, float] = defaultdict(float)
    by_op: dict[str, list] = defaultdict(lambda: [0.0, 0, ""])
    for e in events:
        if e.name == "update":
            continue
        parent, mark, under_opt = e.cpu_parent, None, False
        while parent is not None:
            if parent.name == "update":
                mark = parent
                break
            if parent.name.startswith("Optimizer.step"):
                under_opt = True
            parent = parent.cpu_parent
        if mark is None:
            continue
        if id(mark) not in kept_ids:
            continue
        kind = category(e.name, under_opt or e.name.startswith("Optimizer."))
        by_category[kind] += e.self_cpu_time_total
        row = by_op[e.name]
        row[0], row[1], row[2] = row[0] + e.self_cpu_time_total, row[1] + 1, kind
    by_category["python"] = total_us - sum(by_category.values())
    n = len(kept)
    return {"ms": total_us / 1e3 / n, "flop": flop, "categories": {k: v / total_us for k, v in by_category.items()},
            "ops": {k: (v[0] / 1e3 / n, v[1] / n, v[2]) for k, v in by_op.items()},
            "shapes": {k: v / updates for k, v in shapes.items()},
            "matmul_ms": by_category["matmul"] / 1e3 / n}  # fmt: skip


def gemm_ms(shapes: dict[tuple, float], repeats: int = 20) -> float:
    """ms per update that the update's matrix products take as lone products of the same
    (m, k, n), dtype and memory layout (an operand transposed or not), each timed as torch.mm
    (torch.bmm for a batch) and as oneDNN's linear, the faster of the two and the fastest of
    ``repeats`` calls (thread CPU time): this core's rate on the update's own shapes."""
    from nonprehensile_rl.blocks import onednn_linear  # here: a checkout before it can be profiled too

    total = 0.0
    for (_, batch, m, k, n, dtype, a_t, b_t), count in shapes.items():
        a = torch.randn(batch, k, m).to(dtype).transpose(1, 2) if a_t else torch.randn(batch, m, k).to(dtype)
        b = torch.randn(batch, n, k).to(dtype).transpose(1, 2) if b_t else torch.randn(batch, k, n).to(dtype)
        if batch == 1:
            products = [lambda: torch.mm(a[0], b[0]), lambda: onednn_linear(a[0], b[0].t(), None, False)]
        else:
            products = [lambda: torch.bmm(a, b)]
        best = np.inf
        for product in products:
            for _ in range(3):
                product()
            for _ in range(repeats):
                t0 = time.thread_time()
                product()
                best = min(best, time.thread_time() - t0)
        total += count * best * 1e3
    return total


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--agents", nargs="+", default=list(HYBRID_AGENTS))
    parser.add_argument("--precision", nargs="+", default=["fp32", "bf16"], choices=["fp32", "bf16"])
    parser.add_argument("--updates", type=int, default=8, help="profiled updates per agent and precision")
    parser.add_argument("--top", type=int, default=0, help="print the K operators with the most self time")
    parser.add_argument("--no-gemm", dest="gemm", action="store_false", help="skip the GEMM rate (it needs oneDNN's linear)")
    a = parser.parse_args()
    torch.set_num_threads(1)
    print(f"{cpu_name()}, torch {torch.__version__}, 1 thread, --preset cpu (tiny net, 200 + 200 points, batch 64)")
    header = ["agent", "precision", "ms / update", *CATEGORIES, "GFLOP / update", "GFLOP/s (update)",
              "GFLOP/s (matmul)", "GFLOP/s (gemm alone)"]  # fmt: skip
    rows = []
    for precision in a.precision:
        for name in a.agents:
            p = profile_agent(name, precision, a.updates)
            alone = gemm_ms(p["shapes"]) if a.gemm else float("nan")
            gflop = p["flop"] / 1e9
            rows.append([name, precision, f"{p['ms']:.0f}", *(f"{100 * p['categories'].get(c, 0):.0f} %" for c in CATEGORIES),
                         f"{gflop:.2f}", f"{gflop / p['ms'] * 1e3:.0f}", f"{gflop / p['matmul_ms'] * 1e3:.0f}",
                         f"{gflop / alone * 1e3:.0f}"])  # fmt: skip
            print(" | ".join(rows[-1]), flush=True)
            if a.top:
                for op, (ms, calls, kind) in sorted(p["ops"].items(), key=lambda kv: -kv[1][0])[: a.top]:
                    print(f"    {op:45s} {kind:12s} {ms:8.2f} ms {calls:6.1f} calls")
    print("\n| " + " | ".join(header) + " |\n|" + "---|" * len(header))
    for r in rows:
        print("| " + " | ".join(r) + " |")


if __name__ == "__main__":
    main()
