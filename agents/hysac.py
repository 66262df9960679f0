# HySAC, the hybrid soft actor-critic of Diff-HySAC (Le et al., RA-L 2025, section 2.2), on the
# nonprehensile-gym pose-alignment tasks. A single-file reference in the style of CleanRL's
# sac_continuous_action.py and sac_atari.py, derived line by line from agents/hacman.py, so that
# `diff agents/hacman.py agents/hysac.py` shows exactly what the hybrid soft actor-critic changes.
"""HySAC: a location policy over the object points and a tanh-Gaussian motion policy per point.

The action is hybrid: a contact ``location`` (the index of one of the N observed object points)
and a ``motion`` (3,) in [-1, 1]. The actor maps every object point i to a location logit and
a tanh-Gaussian motion policy pi_m(. | s, i); the critic maps every point to Q(s, i, a_i).
The objective carries the joint entropy H = H(pi_loc) + sum_i pi_loc(i) H(pi_m(. | s, i)) with
two temperatures, each auto-tuned to its own target; expectations over points are computed in
closed form with the probabilities (summed over points, averaged over the batch). Evaluation
takes the most probable location and the mean motion. Run ``python agents/hysac.py --help`` for
the arguments; ``--preset cpu`` gives the CPU-sized setting of the README.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import random
import sys
import time
from dataclasses import dataclass
from typing import Literal

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
import tyro
from torch import nn

import nonprehensile_gym  # noqa: F401  (registers the environment ids)
from nonprehensile_gym.arena import BIN_CENTER
from nonprehensile_gym.objects import load_object_set
from nonprehensile_gym.registration import ENV_IDS

os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")  # deterministic cuBLAS (read at its first call)


@dataclass
class Args:
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment"""
    seed: int = 1
    """seed of the experiment"""
    torch_deterministic: bool = True
    """if toggled, `torch.backends.cudnn.deterministic=True` and deterministic algorithms"""
    cuda: bool = True
    """if toggled, cuda will be enabled when available"""
    track: bool = False
    """if toggled, this experiment will be tracked with Weights and Biases"""
    wandb_project_name: str = "nonprehensile-gym"
    """the wandb's project name"""
    wandb_entity: str | None = None
    """the entity (team) of wandb's project"""
    capture_video: bool = False
    """whether to capture videos of the agent performances (check out `videos` folder; needs EGL)"""
    preset: Literal["paper", "cpu"] = "paper"
    """paper: the paper's setting (a GPU); cpu: the CPU-sized setting (see README); flags given after it override it"""

    # Algorithm specific arguments
    env_id: str = "PoseAlign6D-v0"
    """the id of the environment"""
    object_set: str | None = None
    """object set (procedural44, housekeep44 or a folder); None: the env id's own"""
    num_points: int = 400
    """object points (and as many background points) per observation"""
    camera_resolution: int = 128
    """pixels per side of each depth camera"""
    total_timesteps: int = 200_000
    """total env steps of the experiment (all envs together)"""
    num_envs: int = 1
    """the number of parallel envs (AsyncVectorEnv when > 1)"""
    buffer_size: int = 1_000_000
    """the replay memory buffer size, transitions (shrunk with a message if it cannot fit in RAM)"""
    gamma: float = 0.99
    """the discount factor gamma"""
    tau: float = 0.005
    """target smoothing coefficient"""
    batch_size: int = 64
    """the batch size of sample from the replay memory"""
    learning_starts: int = 10_000
    """env steps of uniformly random actions before learning starts"""
    policy_lr: float = 1e-4
    """the learning rate of the policy network optimizer"""
    q_lr: float = 1e-4
    """the learning rate of the Q network optimizer"""
    utd: float = 2.0
    """gradient updates per env transition"""
    policy_frequency: int = 1
    """the frequency of training the policy (delayed), in critic updates"""
    target_network_frequency: int = 1
    """the frequency of updates for the target networks, in critic updates"""
    net: Literal["paper", "small", "tiny"] = "paper"
    """network preset: paper (PointNet++, 128-d), small (a quarter of the widths), tiny (PointNet)"""
    alpha_loc: float = 0.01
    """initial (or fixed) temperature of the location entropy; alpha H ~ 0.05 per step, below the rewards' 0.1-0.3"""
    alpha_m: float = 0.01
    """initial (or, without autotune, fixed) temperature of the motion entropy"""
    autotune: bool = True
    """automatic tuning of both entropy temperatures"""
    alpha_lr: float = 1e-3
    """the learning rate of the temperatures (log alpha moves ~alpha_lr per update)"""
    target_entropy_loc_scale: float = 0.4
    """target location entropy = scale * log N (0.89 keeps the location nearly uniform for N = 400)"""
    target_entropy_m: float = -3.0
    """target entropy of the motion policy at a point, -|A|"""
    eval_every: int = 10_000
    """evaluate the deterministic policy every this many env steps (0: only at the end)"""
    eval_episodes: int = 20
    """evaluation episodes per split, spread over its objects one by one"""
    save_model: bool = False
    """whether to save the final model into `runs/{run_name}`"""
    checkpoint_every: int = 0
    """write a resumable checkpoint every this many env steps (0: never)"""
    checkpoint_buffer: bool = True
    """include the replay buffer in checkpoints (needed for a resume identical to the uninterrupted run)"""
    resume: str | None = None
    """path of a checkpoint to continue a killed run from"""
    load_model: str | None = None
    """path of a saved model (or checkpoint) to load the networks from"""
    eval_only: bool = False
    """with --load-model: only evaluate and print a table row per split"""
    log_every: int = 100
    """write losses to TensorBoard every this many gradient updates"""
    torch_threads: int = 0
    """torch CPU threads (0: torch's default; 1 is faster on a busy 2-core machine)"""
    bf16: bool = False
    """bf16 autocast of the hidden layers (outputs stay float32); the CPU preset: where native_bf16()"""


def native_bf16() -> bool:
    """Whether this CPU computes bf16 matmuls natively, as oneDNN judges it (x86: AVX512 or AMX;
    arm: BF16): only there is bf16 autocast faster than float32 (1.1-1.8x on the Xeon of the README's
    runs). Elsewhere PyTorch emulates it: measured on an AVX2-only AMD EPYC (Zen 3), tiny net at
    200 + 200 points, HACMan 0.43 updates/s in bf16 against 4.24 in float32, HySAC 0.20 against 2.11."""
    try:
        return torch.backends.mkldnn.is_available() and bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # a build without the check: float32, the safe side
        return False


PRESETS = {
    "paper": {},
    # CPU-sized (2 cores: env and learner); measured per 20k env steps: HACMan ~25 min, HySAC ~55 min (README)
    # (torch_threads 1: with the env on the other core, 2 threads measured 5-10x slower;
    # bf16: 1.1-1.8x faster where the CPU has it, ~10x slower where emulated: native_bf16)
    "cpu": {
        "net": "tiny",
        "num_points": 200,
        "utd": 0.5,
        "total_timesteps": 50_000,
        "learning_starts": 2_000,
        "buffer_size": 100_000,
        "eval_every": 5_000,
        "eval_episodes": 20,
        "env_id": "PoseAlignCubePlanar-v0",
        "torch_threads": 1,
        "bf16": native_bf16(),
    },
}


def parse_args(argv: list[str] | None = None) -> Args:
    """tyro CLI whose defaults are the chosen preset's, so that any flag still overrides it."""
    argv = sys.argv[1:] if argv is None else argv
    preset = "paper"
    for i, a in enumerate(argv):
        if a == "--preset" or a.startswith("--preset="):
            preset = a.split("=", 1)[1] if "=" in a else (argv[i + 1] if i + 1 < len(argv) else "")
    if preset not in PRESETS:  # read before tyro parses: its defaults depend on it
        raise SystemExit(f"error: --preset must be one of {', '.join(PRESETS)}, got {preset!r}")
    args = tyro.cli(Args, args=argv, default=dataclasses.replace(Args(), preset=preset, **PRESETS[preset]))
    return with_saved_args(args, argv)


def with_saved_args(args: Args, argv: list[str]) -> Args:
    """--resume and --load-model: the saved run's arguments become the defaults, so that the network,
    the task and the buffer are the ones the file was written with (a bare `--load-model PATH
    --eval-only` of a `--preset cpu` model builds the tiny net on the cube task, not the paper's on
    PoseAlign6D-v0). A flag given on the command line still overrides its saved value (e.g.
    `--eval-episodes 50`, or another `--env-id` to measure transfer); a `--preset` does not: the
    saved preset and the saved values of the fields it sets are kept."""
    path = args.resume or args.load_model
    if path is None:
        return args
    saved = torch.load(path, map_location="cpu", weights_only=False, mmap=True)["args"]
    fields = {f.name for f in dataclasses.fields(Args)}
    given = {"resume", "load_model", "eval_only"}
    for a in argv:
        if a.startswith("--"):
            name = a[2:].split("=", 1)[0].replace("-", "_")
            given.add(name[3:] if name.startswith("no_") and name[3:] in fields else name)
    given.discard("preset")  # the saved preset names the saved values
    if unknown := sorted(set(saved) - fields):
        print(f"{path}: saved arguments this version does not have, ignored: {unknown}")
    return dataclasses.replace(args, **{k: v for k, v in saved.items() if k in fields and k not in given})


# ----------------------------------------------------------------------------------- environment
def env_kwargs(args: Args, split: str | None = None) -> dict:
    kwargs = {"num_points": args.num_points, "camera_resolution": args.camera_resolution}
    if args.object_set is not None:
        kwargs["object_set"] = args.object_set
    if split is not None:
        kwargs["split"] = split
    return kwargs


def make_env(env_id: str, seed: int, idx: int, capture_video: bool, run_name: str, **kwargs):
    def thunk():
        if capture_video and idx == 0:
            env = gym.make(env_id, render_mode="rgb_array", **kwargs)
            env = gym.wrappers.RecordVideo(env, f"videos/{run_name}")
        else:
            env = gym.make(env_id, **kwargs)
        env = gym.wrappers.RecordEpisodeStatistics(env)
        env.action_space.seed(seed)
        return env

    return thunk


def make_vector_env(args: Args, run_name: str) -> gym.vector.VectorEnv:
    """``num_envs`` workers; gymnasium 1.x autoresets in NEXT_STEP mode (the step after a done
    returns the reset observation with reward 0): the training loop skips that transition."""
    fns = [
        make_env(args.env_id, args.seed + i, i, args.capture_video, run_name, **env_kwargs(args))
        for i in range(args.num_envs)
    ]
    if args.num_envs == 1:
        return gym.vector.SyncVectorEnv(fns, autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)
    return gym.vector.AsyncVectorEnv(fns, autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP)


# ----------------------------------------------------------------------------------- point-cloud network
# A PointNet++ segmentation backbone (Qi et al. 2017; the torch_geometric example HACMan used) in
# pure PyTorch. Geometry (normalisation, farthest-point sampling, ball query, kNN interpolation)
# depends only on the positions, so it is computed once per batch and shared by every backbone
# (actor, critic and their targets). The fast path also runs the set-abstraction MLPs on the real
# neighbours only (ragged) instead of a padded (centres, 64) grid, and the last propagation layer
# on the object rows only; tests/test_agents.py proves it equal to the plain padded path.
NET_PRESETS = {
    # HACMan's widths: SA radii 0.2 / 0.4 (normalised units), FPS ratios 0.2 / 0.25, 128-d features
    "paper": {
        "kind": "pointnet2",
        "sa1": (64, 64, 128),
        "sa2": (128, 128, 256),
        "glob": (256, 512, 1024),
        "fp3": (256, 256),
        "fp2": (256, 128),
        "fp1": (128, 128, 128),
    },
    "small": {
        "kind": "pointnet2",
        "sa1": (16, 16, 32),
        "sa2": (32, 32, 64),
        "glob": (64, 128, 256),
        "fp3": (64, 64),
        "fp2": (64, 64),
        "fp1": (64, 64, 64),
    },
    # PointNet segmentation: per-point MLP, global max-pool, per-point MLP on [local, global]
    "tiny": {"kind": "pointnet", "local": (64, 128), "glob": (256,), "seg": (128, 64)},
}
SA_RATIOS, SA_RADII, MAX_NEIGHBOURS, KNN = (0.2, 0.25), (0.2, 0.4), 64, 3
IN_FEATURES = 4  # per point: object mask (1) and goal flow (3)


def mlp(sizes: tuple[int, ...], last_act: bool = True) -> nn.Sequential:
    layers = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or last_act:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def concat_global(
    layers: nn.Sequential, local: torch.Tensor, glob: torch.Tensor, split: bool
) -> torch.Tensor:
    """layers([local_r, glob]) for every row r of local (B, R, C) with one glob (B, G) per sample.
    split (the fast path): the first Linear's weight is split as [W_local | W_glob] and the glob
    part computed once per sample instead of once per row: the same function, far fewer FLOPs."""
    if not split:
        return layers(torch.cat([local, glob[:, None].expand(-1, local.shape[1], -1)], -1))
    first = layers[0]
    w_local, w_glob = first.weight[:, : local.shape[-1]], first.weight[:, local.shape[-1] :]
    h = F.linear(local, w_local) + F.linear(glob, w_glob, first.bias)[:, None]
    return layers[1:](h)


class MaxPool(torch.autograd.Function):
    """x.amax(dim) with amax's own gradient (split evenly among tied maxima), computed without bool
    tensors: PyTorch's amax backward builds bool masks, which CPUs run far slower than bf16 arithmetic
    (one (64, 400, 128) bf16 pool, forward + backward on the 2-core dev machine: 62 ms with amax,
    31 ms here; the tiny actor's forward + backward 12 % faster). The same losses bit for bit;
    tests/test_agents.py checks value and gradient equal amax's, ties included."""

    @staticmethod
    def forward(ctx, x, dim: int):
        y = x.amax(dim, keepdim=True)
        ctx.save_for_backward(x, y)
        ctx.dim = dim
        return y.squeeze(dim)

    @staticmethod
    def backward(ctx, grad):
        x, y = ctx.saved_tensors
        is_max = torch.sign(x - y) + 1  # 1 where x is the maximum, else 0 (x - y = 0 only where x = y)
        return grad.unsqueeze(ctx.dim) / is_max.sum(ctx.dim, keepdim=True) * is_max, None


def max_pool(x: torch.Tensor, dim: int) -> torch.Tensor:
    """x.amax(dim), with a fast backward (MaxPool)."""
    return MaxPool.apply(x, dim)


class SegmentMax(torch.autograd.Function):
    """out[s] = max of the rows e of x (E, C) with segment[e] = s: the value and the gradient of
    scatter_reduce(..., "amax") (the gradient split evenly among tied maxima) with the same kind of
    backward as MaxPool: gathers and arithmetic instead of scatter_reduce's bool masks, which were a
    third of the paper actor's forward + backward on the 2-core dev machine. Every segment must hold
    at least one row (a ball always contains its centre). Tested equal to scatter_reduce, ties included."""

    @staticmethod
    def forward(ctx, x, segment, num_segments: int):
        index = segment[:, None].expand_as(x)
        out = x.new_full((num_segments, x.shape[1]), float("-inf")).scatter_reduce(0, index, x, "amax")
        ctx.save_for_backward(x, index, out)
        return out

    @staticmethod
    def backward(ctx, grad):
        x, index, out = ctx.saved_tensors
        is_max = torch.sign(x - out.gather(0, index)) + 1  # 1 where x is its segment's maximum, else 0
        count = torch.zeros_like(out).scatter_add_(0, index, is_max)
        return (grad / count).gather(0, index) * is_max, None, None


def segment_max(x: torch.Tensor, segment: torch.Tensor, num_segments: int) -> torch.Tensor:
    """x (E, C), segment (E,) int64 in [0, num_segments) -> (num_segments, C) maxima (SegmentMax)."""
    return SegmentMax.apply(x, segment, num_segments)


def farthest_point_sampling(pos: torch.Tensor, m: int) -> torch.Tensor:
    """pos (B, P, 3) -> (B, m) indices; deterministic: starts at row 0 (an object point)."""
    B, P, _ = pos.shape
    # coordinate-major (B, 3, P): a step's squared distance is then three contiguous vector
    # operations, not a reduction over a dimension of size 3 (the sampling is 2-4x faster on
    # CPU); the same sum (dx^2 + dy^2) + dz^2, so the same centres
    xyz = pos.transpose(1, 2).contiguous()
    dist = torch.full((B, P), float("inf"), device=pos.device)
    far = torch.zeros(B, 1, 1, dtype=torch.long, device=pos.device)
    chosen = []
    for _ in range(m):
        chosen.append(far.view(B))
        d = (xyz - xyz.gather(2, far.expand(B, 3, 1))).square()  # (B, 3, P)
        dist = torch.minimum(dist, d[:, 0] + d[:, 1] + d[:, 2])
        far = dist.argmax(-1).view(B, 1, 1)
    return torch.stack(chosen, 1)


def take_rows(x: torch.Tensor, flat: torch.Tensor) -> torch.Tensor:
    """x (B, P, C), flat (E,) int64 indices b * P + p -> (E, C) = x[b, p]. One index_select on the
    flattened rows, not advanced indexing x[b, p]: the same values, and on CPU its backward
    (index_add_) is about 4x faster than advanced indexing's (index_put_ with accumulation) and, in
    bf16, accumulates the gradient of a row gathered many times (a ball's neighbours) more exactly."""
    return x.reshape(-1, x.shape[-1]).index_select(0, flat)


def gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, P, C), idx (B, ...) -> (B, ..., C) = x[b, idx[b, ...]]."""
    B, P = x.shape[:2]
    offset = torch.arange(B, device=idx.device).view(B, *([1] * (idx.dim() - 1))) * P
    return take_rows(x, (idx + offset).reshape(-1)).view(*idx.shape, x.shape[-1])


def ball_query(ctr: torch.Tensor, src: torch.Tensor, radius: float) -> tuple[torch.Tensor, ...]:
    """ctr (B, M, 3), src (B, P, 3) -> edges (b, m, n), each (E,) int64, sorted by (b, m, n): the
    first MAX_NEIGHBOURS source points n (in index order) within radius of each centre m (as
    torch_geometric's radius(); a centre always contains itself). The cap is applied to the E edges,
    not to a (B, M, P) mask: bool tensor operations are slow on CPU, and the cap rarely binds."""
    b, m, n = (torch.cdist(ctr, src) <= radius).nonzero(as_tuple=True)
    segment = b * ctr.shape[1] + m
    count = torch.bincount(segment, minlength=ctr.shape[0] * ctr.shape[1])
    if count.max() <= MAX_NEIGHBOURS:
        return b, m, n
    start = count.cumsum(0) - count  # the first edge of each segment (the edges are sorted)
    rank = torch.arange(len(segment), device=segment.device) - start[segment]
    keep = rank < MAX_NEIGHBOURS
    return b[keep], m[keep], n[keep]


def knn_weights(dst: torch.Tensor, src: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Inverse squared-distance weights of the k nearest sources: idx, w (B, D, k), w sums to 1."""
    d, idx = torch.cdist(dst, src).topk(k, dim=-1, largest=False)
    w = 1.0 / d.square().clamp_min(1e-16)
    return idx, w / w.sum(-1, keepdim=True)


def normalise(points: torch.Tensor, flow: torch.Tensor, num_object: int):
    """Per-sample normalisation (as HACMan): centre on the mean, divide by the max abs coordinate;
    the flow is expressed in the same normalised units, so that a feature means the same motion
    whatever the scene's extent. points, flow (B, 2N, 3) -> pos (B, 2N, 3), x (B, 2N, 4)."""
    centred = points - points.mean(1, keepdim=True)
    scale = centred.abs().amax(dim=(1, 2), keepdim=True).clamp_min(1e-6)
    mask = torch.zeros_like(points[..., :1])
    mask[:, :num_object] = 1.0  # the mask is implied by the row order of the observation
    return centred / scale, torch.cat([mask, flow / scale], -1)


def geometry(points: torch.Tensor, num_object: int, net: str, ragged: bool = True) -> dict:
    """Everything the backbones need that depends on the positions only: computed once per batch."""
    pos0, _ = normalise(points, torch.zeros_like(points), num_object)
    geo = {"pos0": pos0, "ragged": ragged}
    if NET_PRESETS[net]["kind"] == "pointnet":
        return geo
    src = pos0
    for level, (ratio, radius) in enumerate(zip(SA_RATIOS, SA_RADII), start=1):
        centres = farthest_point_sampling(src, max(1, round(ratio * src.shape[1])))
        ctr = gather(src, centres)
        edges = ball_query(ctr, src, radius)
        if ragged:  # the real (centre, neighbour) pairs only
            geo[f"edges{level}"] = edges  # (b, m, n) each (E,)
        else:  # padded to MAX_NEIGHBOURS per centre, in index order, with a validity mask
            keep = torch.zeros(*ctr.shape[:2], src.shape[1], dtype=torch.bool, device=src.device)
            keep[edges] = True
            rank = torch.arange(keep.shape[-1], device=keep.device)
            order = torch.argsort((~keep).to(torch.int64) * keep.shape[-1] + rank, dim=-1)
            order = order[..., :MAX_NEIGHBOURS]
            geo[f"nbr{level}"], geo[f"valid{level}"] = order, keep.gather(-1, order)
        geo[f"pos{level}"] = ctr
        src = ctr
    # feature propagation: SA2 -> SA1 centres, SA1 centres -> points (object rows only when ragged)
    geo["knn2"] = knn_weights(geo["pos1"], geo["pos2"], KNN)
    geo["knn1"] = knn_weights(pos0[:, :num_object] if ragged else pos0, geo["pos1"], KNN)  # (B, N or 2N, 3)
    return geo


class SetAbstraction(nn.Module):
    """h_m = max_{n in ball(m)} MLP([x_n, pos_n - pos_m])."""

    def __init__(self, c_in: int, widths: tuple[int, ...]):
        super().__init__()
        self.mlp = mlp((c_in + 3, *widths))

    def forward(self, x, pos_src, pos_ctr, geo, level):
        B, M = pos_ctr.shape[:2]
        if geo["ragged"]:
            b, m, n = geo[f"edges{level}"]
            src, ctr = b * pos_src.shape[1] + n, b * M + m  # flat rows of each edge's source and centre
            offsets = take_rows(pos_src, src) - take_rows(pos_ctr, ctr)
            msg = self.mlp(torch.cat([take_rows(x, src), offsets], -1))  # (E, C)
            return segment_max(msg, ctr, B * M).view(B, M, -1)
        nbr, valid = geo[f"nbr{level}"], geo[f"valid{level}"]
        msg = self.mlp(torch.cat([gather(x, nbr), gather(pos_src, nbr) - pos_ctr[:, :, None]], -1))
        return msg.masked_fill(~valid[..., None], float("-inf")).amax(2)  # (B, M, C)


class Backbone(nn.Module):
    """Point cloud -> a feature per object point. forward(points (B, 2N, 3), flow (B, 2N, 3), geo)
    -> (B, N, F); rows 0..N-1 of the observation are the object points."""

    def __init__(self, net: str, num_object: int):
        super().__init__()
        cfg = NET_PRESETS[net]
        self.net, self.kind, self.num_object = net, cfg["kind"], num_object
        if self.kind == "pointnet":
            self.local = mlp((IN_FEATURES + 3, *cfg["local"]))
            self.glob = mlp((cfg["local"][-1], *cfg["glob"]))
            self.seg = mlp((cfg["local"][-1] + cfg["glob"][-1], *cfg["seg"]))
            self.feature_dim = cfg["seg"][-1]
            return
        self.sa1 = SetAbstraction(IN_FEATURES, cfg["sa1"])
        self.sa2 = SetAbstraction(cfg["sa1"][-1], cfg["sa2"])
        self.glob = mlp((cfg["sa2"][-1] + 3, *cfg["glob"]))
        self.fp3 = mlp((cfg["sa2"][-1] + cfg["glob"][-1], *cfg["fp3"]))
        self.fp2 = mlp((cfg["fp3"][-1] + cfg["sa1"][-1], *cfg["fp2"]))
        self.fp1 = mlp((cfg["fp2"][-1] + IN_FEATURES, *cfg["fp1"]))
        self.feature_dim = cfg["fp1"][-1]

    def forward(self, points, flow, geo=None, rows=None):
        """rows (B, R) int64: only these object rows (the fast path computes the last layer on them
        alone, e.g. the stored location in the critic loss); None: all N object rows."""
        geo = geometry(points, self.num_object, self.net, ragged=False) if geo is None else geo
        N, pos0 = self.num_object, geo["pos0"]
        _, x0 = normalise(points, flow, N)
        if not geo["ragged"]:  # plain path: every row of the cloud, then the requested ones
            out = self._forward(x0, pos0, geo, slice(None))[:, :N]
            return out if rows is None else gather(out, rows)
        return self._forward(x0, pos0, geo, slice(0, N) if rows is None else rows)

    def _forward(self, x0, pos0, geo, rows):
        pick = (lambda t: t[:, rows]) if isinstance(rows, slice) else (lambda t: gather(t, rows))
        if self.kind == "pointnet":
            h = self.local(torch.cat([x0, pos0], -1))  # (B, 2N, C)
            g = self.glob(max_pool(h, 1))  # (B, G): a global feature of the whole scene
            return concat_global(self.seg, pick(h), g, geo["ragged"])
        x1 = self.sa1(x0, pos0, geo["pos1"], geo, 1)  # (B, M1, C1)
        x2 = self.sa2(x1, geo["pos1"], geo["pos2"], geo, 2)  # (B, M2, C2)
        g = max_pool(self.glob(torch.cat([x2, geo["pos2"]], -1)), 1)  # (B, G): global set abstraction
        y2 = concat_global(self.fp3, x2, g, geo["ragged"])  # interpolation from one source: a broadcast
        idx, w = geo["knn2"]
        y1 = self.fp2(torch.cat([(gather(y2, idx) * w[..., None]).sum(2), x1], -1))
        idx, w = (pick(t) for t in geo["knn1"])  # the 3 nearest SA1 centres of each requested row
        return self.fp1(torch.cat([(gather(y1, idx) * w[..., None]).sum(2), pick(x0)], -1))


class head(nn.Module):
    """Per-point MLP 128-128 on a backbone feature (HACMan's map heads). The output layer always runs
    in float32, also under --bf16 autocast: Q values and motions need more than bf16's 3 digits."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.hidden, self.out = mlp((c_in, 128, 128)), nn.Linear(128, c_out)

    def forward(self, x):
        h = self.hidden(x)
        with torch.autocast(h.device.type, enabled=False):
            return self.out(h.float())


LOG_STD_MAX, LOG_STD_MIN = 2, -5


class Actor(nn.Module):
    """Actor map: for every object point i a location logit and the mean and log-std of a
    tanh-Gaussian motion policy. forward -> logits (B, N), mean (B, N, 3), log_std (B, N, 3)."""

    def __init__(self, net: str, num_object: int):
        super().__init__()
        self.backbone = Backbone(net, num_object)
        self.motion = head(self.backbone.feature_dim, 6)
        self.location = head(self.backbone.feature_dim, 1)

    def forward(self, points, flow, geo=None):
        feature = self.backbone(points, flow, geo)
        mean, log_std = self.motion(feature).chunk(2, -1)
        # CleanRL's soft bound of the log-std to [LOG_STD_MIN, LOG_STD_MAX]
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (torch.tanh(log_std) + 1)
        return self.location(feature).squeeze(-1), mean, log_std


def tanh_gaussian_log_prob(u: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """log pi_m(a) of a = tanh(u), u ~ N(mean, std^2), summed over the 3 motion axes, (...,):
    the Gaussian log-density minus the log-Jacobian of tanh, log(1 - tanh(u)^2 + 1e-6) (CleanRL)."""
    gaussian = -0.5 * ((u - mean) / log_std.exp()) ** 2 - log_std - 0.5 * np.log(2 * np.pi)
    return (gaussian - torch.log(1 - torch.tanh(u) ** 2 + 1e-6)).sum(-1)


def sample_motion(mean: torch.Tensor, log_std: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Reparameterised a = tanh(mean + std * eps) at every point; returns a (..., 3), log pi_m(a) (...)."""
    u = mean + log_std.exp() * torch.randn_like(mean)
    return torch.tanh(u), tanh_gaussian_log_prob(u, mean, log_std)


class TwinCritic(nn.Module):
    """Twin critic maps on one critic backbone: Q_k(s, i, a_i) = MLP_k([feature_i, a_i])."""

    def __init__(self, net: str, num_object: int):
        super().__init__()
        self.backbone = Backbone(net, num_object)
        self.q1 = head(self.backbone.feature_dim + 3, 1)
        self.q2 = head(self.backbone.feature_dim + 3, 1)

    def heads(self, feature, motion):
        """feature (..., F), motion (..., 3) -> Q1, Q2 (...)."""
        h = torch.cat([feature, motion], -1)
        return self.q1(h).squeeze(-1), self.q2(h).squeeze(-1)


# ----------------------------------------------------------------------------------- replay buffer
class ReplayBuffer:
    """Compact replay for the dict observations: every observation is stored ONCE (a transition
    refers to its observation and next observation by index, so the final observation of an
    episode is just one more stored observation), as float16:
      points: xyz - BIN_CENTER, (2N, 3) float16, |xyz - centre| < 0.55 m -> rounding <= 0.25 mm;
      flow:   object rows only (the background's is 0 by the env's spec), (N, 3) float16,
              relative rounding <= 2^-11 (<= 0.25 mm for flows up to 0.5 m);
      mask:   not stored, implied by the row order (rows 0..N-1 are the object).
    Observations live in a ring of ``1.2 * buffer_size`` slots (one per transition plus one per
    episode of ~5+ steps); the oldest transitions are dropped when the transitions' ring is full or
    their observation has been overwritten, so with very short episodes fewer than buffer_size
    transitions are kept. Bytes per observation: 18 N (7.2 kB at N = 400: 8.6 GB per 1e6 transitions).
    """

    def __init__(self, buffer_size: int, num_object: int, num_envs: int, device):
        self.size, self.num_object, self.num_envs, self.device = buffer_size, num_object, num_envs, device
        self.obs_slots = buffer_size + buffer_size // 5 + 2 * num_envs
        self.points = np.zeros((self.obs_slots, 2 * num_object, 3), np.float16)  # allocated lazily by the OS
        self.flow = np.zeros((self.obs_slots, num_object, 3), np.float16)
        self.obs_id = np.zeros(buffer_size, np.int64)  # global observation ids (slot = id % obs_slots)
        self.next_obs_id = np.zeros(buffer_size, np.int64)
        self.location = np.zeros(buffer_size, np.int64)
        self.motion = np.zeros((buffer_size, 3), np.float32)
        self.reward = np.zeros(buffer_size, np.float32)
        self.terminated = np.zeros(buffer_size, np.float32)
        self.obs_written = 0  # observations ever written
        self.start = self.end = 0  # global ids of the oldest valid and the next transition

    @staticmethod
    def bytes_needed(buffer_size: int, num_object: int, num_envs: int = 1) -> int:
        obs = (buffer_size + buffer_size // 5 + 2 * num_envs) * (2 * num_object * 3 + num_object * 3) * 2
        return obs + buffer_size * (8 + 8 + 8 + 12 + 4 + 4)

    def __len__(self):
        return self.end - self.start

    def add_obs(self, points: np.ndarray, flow: np.ndarray) -> int:
        """Store one observation (points (2N, 3), flow (2N, 3) float32); returns its id."""
        slot = self.obs_written % self.obs_slots
        self.points[slot] = points - BIN_CENTER
        self.flow[slot] = flow[: self.num_object]
        self.obs_written += 1
        # drop transitions whose observation was overwritten (ids within one vector step may be out of
        # order by < num_envs, hence the margin)
        oldest = self.obs_written - self.obs_slots + self.num_envs
        while self.start < self.end and self.obs_id[self.start % self.size] < oldest:
            self.start += 1
        return self.obs_written - 1

    def add(self, obs_id: int, next_obs_id: int, location: int, motion, reward: float, terminated: bool):
        j = self.end % self.size
        self.obs_id[j], self.next_obs_id[j], self.location[j] = obs_id, next_obs_id, location
        self.motion[j], self.reward[j], self.terminated[j] = motion, reward, float(terminated)
        self.end += 1
        self.start = max(self.start, self.end - self.size)

    def observations(self, ids: np.ndarray):
        """(points (B, 2N, 3), flow (B, 2N, 3)) float32 tensors of the given observation ids."""
        slots = ids % self.obs_slots
        points = torch.from_numpy(self.points[slots].astype(np.float32) + BIN_CENTER.astype(np.float32))
        flow = torch.zeros_like(points)
        flow[:, : self.num_object] = torch.from_numpy(self.flow[slots].astype(np.float32))
        return points.to(self.device), flow.to(self.device)

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict:
        j = rng.integers(self.start, self.end, batch_size) % self.size
        t = lambda a: torch.from_numpy(a[j]).to(self.device)
        return {
            "obs": self.observations(self.obs_id[j]),
            "next_obs": self.observations(self.next_obs_id[j]),
            "location": t(self.location),
            "motion": t(self.motion),
            "reward": t(self.reward),
            "terminated": t(self.terminated),
        }

    def state_dict(self) -> dict:
        """The filled part only (a resumed run then continues bit for bit), as tensors sharing the
        arrays' memory: torch.load(mmap=True) then reads a checkpoint's args without its buffer."""
        n_obs = min(self.obs_written, self.obs_slots)
        return dict(
            points=torch.from_numpy(self.points[:n_obs]),
            flow=torch.from_numpy(self.flow[:n_obs]),
            size=self.size,
            obs_slots=self.obs_slots,
            obs_written=self.obs_written,
            start=self.start,
            end=self.end,
            **{
                k: torch.from_numpy(getattr(self, k)[: min(self.end, self.size)])
                for k in ("obs_id", "next_obs_id", "location", "motion", "reward", "terminated")
            },
        )

    def load_state_dict(self, state: dict):
        saved = (state.get("size", self.size), state.get("obs_slots", self.obs_slots))
        if saved != (self.size, self.obs_slots):  # the ids index rings of the saved sizes
            raise ValueError(
                f"--buffer-size, --num-envs: the checkpoint's buffer has {saved[0]} transitions and "
                f"{saved[1]} observation slots, this run's {self.size} and {self.obs_slots}; resume with "
                "the checkpoint's (the defaults of --resume) on a machine with the memory for them"
            )
        n_obs = len(state["points"])
        self.points[:n_obs], self.flow[:n_obs] = np.asarray(state["points"]), np.asarray(state["flow"])
        for k in ("obs_id", "next_obs_id", "location", "motion", "reward", "terminated"):
            getattr(self, k)[: len(state[k])] = np.asarray(state[k])
        self.obs_written, self.start, self.end = state["obs_written"], state["start"], state["end"]


def store_transitions(
    rb: ReplayBuffer, obs_ids, prev_done, next_obs, location, motion, rewards, terminations, infos
):
    """The boundary rule of the environment's contract, for one vector step (updates obs_ids in place):
    no transition across an episode boundary (NEXT_STEP autoreset: after a done, the next step only
    returns the new episode's first observation, with reward 0) and none with a diverged simulation
    (its observation is a placeholder); termination (success) is stored so that it stops
    bootstrapping, truncation (10 steps) is not: it bootstraps. Every stored observation once."""
    physics_error = infos.get("_physics_error", np.zeros(len(obs_ids), bool))
    for i in range(len(obs_ids)):
        if prev_done[i]:  # next_obs[i] is the new episode's first observation: nothing to learn from
            obs_ids[i] = rb.add_obs(next_obs["points"][i], next_obs["goal_flow"][i])
            continue
        if physics_error[i]:  # the env resets on the next step
            continue
        next_id = rb.add_obs(next_obs["points"][i], next_obs["goal_flow"][i])
        rb.add(obs_ids[i], next_id, location[i], motion[i], rewards[i], terminations[i])
        obs_ids[i] = next_id


def fit_buffer_size(args: Args) -> int:
    """The requested buffer size, or the largest that fits in 60 % of this machine's available RAM."""
    try:
        with open("/proc/meminfo") as f:
            avail = next(int(line.split()[1]) * 1024 for line in f if line.startswith("MemAvailable"))
    except (OSError, StopIteration):
        return args.buffer_size
    size = args.buffer_size
    while size > 1000 and ReplayBuffer.bytes_needed(size, args.num_points, args.num_envs) > 0.6 * avail:
        size //= 2
    if size != args.buffer_size:
        print(
            f"buffer_size {args.buffer_size} needs {ReplayBuffer.bytes_needed(args.buffer_size, args.num_points) / 1e9:.1f}"
            f" GB; {avail / 1e9:.1f} GB available: using {size}"
        )
    return size


# ----------------------------------------------------------------------------------- the policy
def to_tensor(obs: dict, device) -> tuple[torch.Tensor, torch.Tensor]:
    return (
        torch.as_tensor(obs["points"], dtype=torch.float32, device=device),
        torch.as_tensor(obs["goal_flow"], dtype=torch.float32, device=device),
    )


@torch.no_grad()
def act(actor, points, flow, args: Args, deterministic: bool):
    """Sample the hybrid policy: location ~ pi_loc, motion ~ pi_m(. | s, location); deterministic:
    the most probable location and the mean motion tanh(mean). Returns location (B,) int64 and
    motion (B, 3) float32 numpy arrays. The critic is not needed: the location is the actor's."""
    with torch.autocast(points.device.type, dtype=torch.bfloat16, enabled=args.bf16):
        logits, mean, log_std = actor(points, flow, geometry(points, args.num_points, args.net))
    logits, mean, log_std = logits.float(), mean.float(), log_std.float()
    if deterministic:
        location = logits.argmax(-1)
    else:
        location = torch.multinomial(F.softmax(logits, -1), 1).squeeze(-1)
    rows = torch.arange(len(location), device=location.device)
    mean, log_std = mean[rows, location], log_std[rows, location]  # (B, 3) at the chosen point
    motion = torch.tanh(mean) if deterministic else sample_motion(mean, log_std)[0]
    return location.cpu().numpy(), motion.cpu().numpy().astype(np.float32)


# ----------------------------------------------------------------------------------- evaluation
def evaluate(actor, critic, args: Args, device, eval_envs: dict) -> dict:
    """The deterministic policy on each split, object by object through ``reset(options={"object": ...})``
    (``eval_episodes`` per split spread evenly over its objects, fixed seeds); splits without
    objects are skipped (the cube set has only "train").
    Returns {split: {"success": [...], "distance": [...], "objects": [...]}}."""
    ids = ENV_IDS[args.env_id]
    set_name = args.object_set or ids.get("object_set", "procedural44")
    objects = load_object_set(set_name)
    results = {}
    actor.eval(), critic.eval()
    for split in ("train", "unseen_instance", "unseen_category"):
        names = objects.names(split)
        if not names:
            continue
        res = results[split] = {"success": [], "distance": [], "objects": []}
        for ep in range(args.eval_episodes):
            name = names[ep * len(names) // args.eval_episodes]  # evenly over the objects, in blocks
            env = eval_envs.get(split)
            if env is None:
                env = eval_envs[split] = gym.make(args.env_id, **env_kwargs(args, split))
            obs, info = env.reset(seed=100_000 + ep, options={"object": name})
            if info.get("object") != name:  # the env ignores reset options: one env per object instead
                key = (split, name)
                if key not in eval_envs:
                    eval_envs[key] = gym.make(args.env_id, objects=[name], **env_kwargs(args, split))
                env = eval_envs[key]
                obs, info = env.reset(seed=100_000 + ep)
            done = False
            while not done:
                points, flow = to_tensor(obs, device)
                location, motion = act(actor, points[None], flow[None], args, deterministic=True)
                obs, _, terminated, truncated, info = env.step(
                    {"location": int(location[0]), "motion": motion[0]}
                )
                done = terminated or truncated
            res["success"].append(float(info["is_success"]))
            res["distance"].append(float(info["distance"]))
            res["objects"].append(name)
    actor.train(), critic.train()
    return results


def print_eval_table(results: dict, header: str = ""):
    print(f"| {header:<24} | split           | success       | final distance (m) | episodes |")
    for split, r in results.items():
        s = np.array(r["success"])
        print(
            f"| {'':<24} | {split:<15} | {s.mean():.2f} +- {s.std():.2f} | {np.mean(r['distance']):.4f}"
            f"             | {len(s):>8} |"
        )


# ----------------------------------------------------------------------------------- the update equations
def soft_target(
    reward, terminated, next_logits, min_qf_next, next_motion_log_prob, alpha_loc, alpha_m, gamma: float
) -> torch.Tensor:
    """HySAC's critic target (the paper's y_t, section 2.2, with one temperature per entropy term
    where the paper writes one alpha for their sum, as REFERENCE.md's two auto-tuned temperatures),
    (B,): reward, terminated (B,); at s', next_logits (B, N) of pi_loc,
    min_qf_next (B, N) = min(Q1', Q2')(s', i, a'_i) and next_motion_log_prob (B, N) = log pi_m(a'_i | s', i)
    with a'_i ~ pi_m(. | s', i) at EVERY point. The soft value, in closed form over the locations:
    V(s') = sum_i pi_loc(i|s') [Q'_i - alpha_loc log pi_loc(i|s') - alpha_m log pi_m(a'_i|s', i)];
    y = r + gamma (1 - terminated) V(s'). Not clamped (unlike HACMan): the entropy bonus can make
    a soft value positive."""
    log_pi = F.log_softmax(next_logits, -1)
    next_v = (log_pi.exp() * (min_qf_next - alpha_loc * log_pi - alpha_m * next_motion_log_prob)).sum(-1)
    return reward + gamma * (1.0 - terminated) * next_v


def hysac_actor_loss(logits, min_qf_pi, motion_log_prob, alpha_loc, alpha_m):
    """HySAC's actor loss (the paper's J_i, section 2.2, summed over the points with the location
    probabilities; the paper's alpha log pi_i split as alpha_loc log pi_loc + alpha_m log pi_m):
    J = mean_batch sum_i pi_loc(i|s) [alpha_loc log pi_loc(i|s) + alpha_m log pi_m(a_i|s, i) - Q(s, i, a_i)],
    logits, min_qf_pi, motion_log_prob (B, N) with a_i reparameterised. The location probabilities
    and the motions both receive gradients. Returns loss, log pi_loc (B, N)."""
    log_pi = F.log_softmax(logits, -1)
    return (log_pi.exp() * (alpha_loc * log_pi + alpha_m * motion_log_prob - min_qf_pi)).sum(
        -1
    ).mean(), log_pi


def temperature_losses(
    log_alpha_loc, log_alpha_m, log_pi, motion_log_prob, target_loc: float, target_m: float
):
    """The two temperature losses (CleanRL's, on alpha itself), log_pi and motion_log_prob (B, N):
    loss_loc = mean_b -alpha_loc (sum_i pi_i log pi_i + target_loc)         (location entropy vs its target)
    loss_m   = mean_b -alpha_m (sum_i pi_i log pi_m(a_i|s, i) + target_m)   (expected motion entropy vs -|A|)
    Each temperature rises while its entropy is below target and falls while above."""
    pi = log_pi.exp().detach()
    loc_log_prob = (pi * log_pi.detach()).sum(-1)  # -H(pi_loc), (B,)
    m_log_prob = (pi * motion_log_prob.detach()).sum(-1)  # -E_i H(pi_m(. | s, i)) (one-sample estimate)
    loss_loc = (-log_alpha_loc.exp() * (loc_log_prob + target_loc)).mean()
    loss_m = (-log_alpha_m.exp() * (m_log_prob + target_m)).mean()
    return loss_loc, loss_m


# ----------------------------------------------------------------------------------- training
def train(args: Args) -> dict:
    """Train (or, with --eval-only, evaluate). Returns {"losses": [...], "eval": [...], "run_dir": ...};
    losses: one dict per gradient update (the tests compare them between runs)."""
    run_name = f"{args.env_id}__{args.exp_name}__{args.seed}__{int(time.time())}"
    resume = torch.load(args.resume, map_location="cpu", weights_only=False) if args.resume else None
    if resume is not None:
        run_name = resume["run_name"]  # continue writing into the killed run's folder
    run_dir = f"runs/{run_name}"
    from torch.utils.tensorboard import SummaryWriter

    if args.track and not args.eval_only:
        import wandb

        wandb.init(
            project=args.wandb_project_name,
            entity=args.wandb_entity,
            sync_tensorboard=True,
            config=vars(args),
            name=run_name,
            monitor_gym=True,
            save_code=True,
        )
    writer = SummaryWriter(run_dir)
    writer.add_text(
        "hyperparameters", "|param|value|\n|-|-|\n" + "\n".join(f"|{k}|{v}|" for k, v in vars(args).items())
    )

    # TRY NOT TO MODIFY: seeding
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    # warn_only: a CUDA op without a deterministic kernel warns instead of stopping the run (CPU is exact)
    torch.use_deterministic_algorithms(args.torch_deterministic, warn_only=True)
    # deterministic mode otherwise fills every new tensor with NaN first: a third of a CPU update here
    torch.utils.deterministic.fill_uninitialized_memory = False
    rng = np.random.default_rng(args.seed)  # actions and batch sampling
    if args.torch_threads:
        torch.set_num_threads(args.torch_threads)
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")
    amp = lambda: torch.autocast(device.type, dtype=torch.bfloat16, enabled=args.bf16)
    if args.bf16 and device.type == "cpu" and not native_bf16():  # e.g. a bf16 run resumed elsewhere
        print("warning: bf16 autocast on a CPU without native bf16 is emulated, ~10x slower: pass --no-bf16")

    N = args.num_points
    actor = Actor(args.net, N).to(device)
    qf = TwinCritic(args.net, N).to(device)
    if args.load_model:
        model = torch.load(args.load_model, map_location=device, weights_only=False)
        actor.load_state_dict(model["actor"]), qf.load_state_dict(model["qf"])
    qf_target = copy.deepcopy(qf)  # SAC has no target actor
    for p in qf_target.parameters():
        p.requires_grad_(False)
    q_optimizer = torch.optim.Adam(qf.parameters(), lr=args.q_lr)
    actor_optimizer = torch.optim.Adam(actor.parameters(), lr=args.policy_lr)

    # Automatic entropy tuning: one temperature per entropy term, each with its own target
    target_loc = args.target_entropy_loc_scale * float(np.log(N))
    log_alpha_loc = torch.tensor(float(np.log(args.alpha_loc)), device=device, requires_grad=True)
    log_alpha_m = torch.tensor(float(np.log(args.alpha_m)), device=device, requires_grad=True)
    a_optimizer = torch.optim.Adam([log_alpha_loc, log_alpha_m], lr=args.alpha_lr)
    print(
        f"{args.exp_name}: net {args.net}, {sum(p.numel() for p in actor.backbone.parameters()) / 1e6:.2f} M "
        f"parameters per backbone, {N} + {N} points, device {device}"
    )

    eval_envs: dict = {}
    if args.eval_only:
        results = evaluate(actor, qf, args, device, eval_envs)
        print_eval_table(results, os.path.basename(args.load_model or "untrained"))
        return {"losses": [], "eval": [(0, results)], "run_dir": run_dir}

    envs = make_vector_env(args, run_name)
    buffer_size = fit_buffer_size(args)
    args = dataclasses.replace(args, buffer_size=buffer_size)  # the size in use, also in checkpoints
    rb = ReplayBuffer(buffer_size, N, args.num_envs, device)
    print(
        f"replay buffer: {buffer_size} transitions, up to "
        f"{ReplayBuffer.bytes_needed(buffer_size, N, args.num_envs) / 1e9:.2f} GB when full"
    )
    print(
        f"{args.learning_starts} uniform random env steps first, then {args.utd} updates per env step; "
        "the ETA (eta in the bar) comes with the first update"
    )

    global_step, num_updates, update_credit = 0, 0, 0.0
    if resume is not None:
        actor.load_state_dict(resume["actor"]), qf.load_state_dict(resume["qf"])
        qf_target.load_state_dict(resume["qf_target"])
        (
            actor_optimizer.load_state_dict(resume["actor_optimizer"]),
            q_optimizer.load_state_dict(resume["q_optimizer"]),
        )
        with torch.no_grad():
            log_alpha_loc.copy_(resume["log_alpha_loc"]), log_alpha_m.copy_(resume["log_alpha_m"])
        a_optimizer.load_state_dict(resume["a_optimizer"])
        if resume["buffer"] is not None:
            rb.load_state_dict(resume["buffer"])
        global_step, num_updates, update_credit = (
            resume["global_step"],
            resume["num_updates"],
            resume["update_credit"],
        )
        rng.bit_generator.state = resume["numpy_rng"]
        torch.set_rng_state(resume["torch_rng"])
        if resume.get("cuda_rng") is not None and device.type == "cuda":
            torch.cuda.set_rng_state(resume["cuda_rng"], device)
        print(f"resumed {args.resume} at env step {global_step}, update {num_updates}")

    def reset_envs(step: int):
        """Reset every env with a seed derived from (seed, step): the start and every checkpoint
        are episode boundaries, so that a resumed run sees the same episodes as an uninterrupted one."""
        seed = int(np.random.SeedSequence([args.seed, step]).generate_state(1)[0] % 2**31)
        obs, _ = envs.reset(seed=seed)
        return obs

    # TRY NOT TO MODIFY: start the game
    obs = reset_envs(global_step)
    if resume is not None and resume["buffer"] is not None:
        obs_ids = np.array(resume["obs_ids"])  # these observations are already in the buffer
    else:
        obs_ids = np.array([rb.add_obs(obs["points"][i], obs["goal_flow"][i]) for i in range(args.num_envs)])
    prev_done = np.zeros(args.num_envs, bool)
    losses, eval_history, episode_stats = [], [], {"success": [], "distance": []}
    latest: dict = {}  # the newest value of every logged figure, for the progress bar
    start_time, start_step, update_time, updates_timed = time.time(), global_step, 0.0, 0
    progress = _progress(args.total_timesteps, global_step)

    def rates() -> tuple[float, float, float]:
        """env steps/s and updates/s, measured apart (tqdm's rate mixes in the warm-up), and the
        seconds still to go at these rates; needs at least one timed update."""
        env_rate = (global_step - start_step) / max(time.time() - start_time - update_time, 1e-9)
        ups = updates_timed / update_time
        return env_rate, ups, (args.total_timesteps - global_step) * (1 / env_rate + args.utd / ups)

    while global_step < args.total_timesteps:
        # ALGO LOGIC: put action logic here
        if global_step < args.learning_starts:  # uniform warm-up: any object point, any motion
            location = rng.integers(0, N, args.num_envs)
            motion = rng.uniform(-1.0, 1.0, (args.num_envs, 3)).astype(np.float32)
        else:
            location, motion = act(actor, *to_tensor(obs, device), args, deterministic=False)

        # TRY NOT TO MODIFY: execute the game and log data.
        next_obs, rewards, terminations, truncations, infos = envs.step(
            {"location": location, "motion": motion}
        )
        global_step += args.num_envs
        progress.update(args.num_envs)

        store_transitions(rb, obs_ids, prev_done, next_obs, location, motion, rewards, terminations, infos)
        done = (terminations | truncations) & ~prev_done
        for i in np.flatnonzero(done):
            episode_stats["success"].append(float(infos["is_success"][i]))
            episode_stats["distance"].append(float(infos["distance"][i]))
        prev_done = terminations | truncations
        obs = next_obs

        # ALGO LOGIC: training.
        if global_step > args.learning_starts and len(rb) >= args.batch_size:
            update_credit += args.utd * args.num_envs
            while update_credit >= 1.0:
                update_credit -= 1.0
                t0 = time.perf_counter()
                data = rb.sample(args.batch_size, rng)
                (points, flow), (next_points, next_flow) = data["obs"], data["next_obs"]
                geo, next_geo = geometry(points, N, args.net), geometry(next_points, N, args.net)
                alpha_loc, alpha_m = log_alpha_loc.exp().item(), log_alpha_m.exp().item()
                with torch.no_grad(), amp():
                    next_logits, next_mean, next_log_std = actor(next_points, next_flow, next_geo)
                    # a'_i ~ pi_m(. | s', i) at every point: (B, N, 3), log-probs (B, N)
                    next_motion, next_motion_log_prob = sample_motion(next_mean, next_log_std)
                    # Q'_i = min(Q1', Q2')(s', i, a'_i) on the target critic maps, (B, N)
                    qf1_next, qf2_next = qf_target.heads(
                        qf_target.backbone(next_points, next_flow, next_geo), next_motion
                    )
                    next_q_value = soft_target(
                        data["reward"],
                        data["terminated"],
                        next_logits,
                        torch.min(qf1_next, qf2_next),
                        next_motion_log_prob,
                        alpha_loc,
                        alpha_m,
                        args.gamma,
                    )

                # Q_k(s, a) at the stored location and motion; the critic loss is SAC's
                with amp():
                    feature = qf.backbone(points, flow, geo, rows=data["location"][:, None])[:, 0]  # (B, F)
                    qf1_a_values, qf2_a_values = qf.heads(feature, data["motion"])
                qf1_loss = F.mse_loss(qf1_a_values, next_q_value)
                qf2_loss = F.mse_loss(qf2_a_values, next_q_value)
                qf_loss = qf1_loss + qf2_loss
                q_optimizer.zero_grad()
                qf_loss.backward()
                q_optimizer.step()
                num_updates += 1
                record = {
                    "update": num_updates,
                    "global_step": global_step,
                    "qf_loss": qf_loss.item(),
                    "qf1_values": qf1_a_values.mean().item(),
                }

                if num_updates % args.policy_frequency == 0:
                    with torch.no_grad(), amp():  # the critic backbone does not depend on the actor
                        q_feature = qf.backbone(points, flow, geo)
                    with amp():
                        logits, mean, log_std = actor(points, flow, geo)
                        # reparameterised a_i ~ pi_m(. | s, i) at every point
                        motion_pi, motion_log_prob = sample_motion(mean, log_std)
                        qf1_pi, qf2_pi = qf.heads(q_feature, motion_pi)  # (B, N)
                    actor_loss, log_pi = hysac_actor_loss(
                        logits, torch.min(qf1_pi, qf2_pi), motion_log_prob, alpha_loc, alpha_m
                    )
                    actor_optimizer.zero_grad()
                    actor_loss.backward(inputs=list(actor.parameters()))  # not into the critic's weights
                    actor_optimizer.step()
                    record["actor_loss"] = actor_loss.item()
                    if args.autotune:
                        alpha_loc_loss, alpha_m_loss = temperature_losses(
                            log_alpha_loc,
                            log_alpha_m,
                            log_pi,
                            motion_log_prob,
                            target_loc,
                            args.target_entropy_m,
                        )
                        a_optimizer.zero_grad()
                        (alpha_loc_loss + alpha_m_loss).backward()
                        a_optimizer.step()
                        record["alpha_loc_loss"], record["alpha_m_loss"] = (
                            alpha_loc_loss.item(),
                            alpha_m_loss.item(),
                        )
                    pi = log_pi.exp().detach()
                    record["location_entropy"] = -(pi * log_pi.detach()).sum(-1).mean().item()
                    record["motion_entropy"] = -(pi * motion_log_prob.detach()).sum(-1).mean().item()
                    record["alpha_loc"], record["alpha_m"] = alpha_loc, alpha_m

                if num_updates % args.target_network_frequency == 0:  # Polyak averaging
                    with torch.no_grad():
                        for param, target_param in zip(qf.parameters(), qf_target.parameters()):
                            target_param.data.mul_(1 - args.tau).add_(args.tau * param.data)
                update_time += time.perf_counter() - t0
                updates_timed += 1
                # an honest ETA: tqdm's rate so far is mostly the warm-up's (no updates)
                if updates_timed == 50:
                    env_rate, ups, eta = rates()
                    progress.write(
                        f"{env_rate:.1f} env steps/s, {ups:.2f} updates/s: about "
                        f"{eta / 3600:.1f} h ({eta / 60:.0f} min) to go for {args.total_timesteps} env steps"
                    )
                losses.append(record)
                latest.update(record)
                if num_updates % args.log_every == 0:
                    for k, v in record.items():
                        if k not in ("update", "global_step"):
                            writer.add_scalar(f"losses/{k}", v, global_step)

        # charts: once per log interval of env steps
        if global_step % (args.log_every * args.num_envs) < args.num_envs:
            sps = (global_step - start_step) / (time.time() - start_time)
            ups = updates_timed / update_time if update_time else 0.0
            writer.add_scalar("charts/SPS", sps, global_step)
            writer.add_scalar("charts/updates_per_second", ups, global_step)
            postfix = {"sps": f"{sps:.1f}", "ups": f"{ups:.1f}", "buffer": len(rb)}
            if episode_stats["success"]:
                writer.add_scalar("charts/success_rate", np.mean(episode_stats["success"]), global_step)
                writer.add_scalar("charts/final_distance", np.mean(episode_stats["distance"]), global_step)
                postfix["success"] = f"{np.mean(episode_stats['success']):.2f}"
                episode_stats = {"success": [], "distance": []}
            for key, short in BAR_FIGURES.items():
                if key in latest:
                    postfix[short] = f"{latest[key]:.3g}"
            if updates_timed:
                postfix["eta"] = f"{rates()[2] / 3600:.1f}h"
            progress.set_postfix(postfix)

        if (
            args.eval_every
            and global_step % args.eval_every < args.num_envs
            and global_step < args.total_timesteps
        ):
            eval_history.append(
                (global_step, _log_eval(evaluate(actor, qf, args, device, eval_envs), writer, global_step))
            )

        if args.checkpoint_every and global_step % args.checkpoint_every < args.num_envs:
            # a checkpoint is an episode boundary for every env (see reset_envs)
            obs = reset_envs(global_step)
            obs_ids = np.array(
                [rb.add_obs(obs["points"][i], obs["goal_flow"][i]) for i in range(args.num_envs)]
            )
            prev_done[:] = False
            torch.save(
                {
                    "run_name": run_name,
                    "args": vars(args),
                    "actor": actor.state_dict(),
                    "qf": qf.state_dict(),
                    "qf_target": qf_target.state_dict(),
                    "log_alpha_loc": log_alpha_loc.detach().cpu(),
                    "log_alpha_m": log_alpha_m.detach().cpu(),
                    "a_optimizer": a_optimizer.state_dict(),
                    "actor_optimizer": actor_optimizer.state_dict(),
                    "q_optimizer": q_optimizer.state_dict(),
                    "global_step": global_step,
                    "num_updates": num_updates,
                    "update_credit": update_credit,
                    "numpy_rng": rng.bit_generator.state,
                    "torch_rng": torch.get_rng_state(),
                    "cuda_rng": torch.cuda.get_rng_state(device) if device.type == "cuda" else None,
                    "buffer": rb.state_dict() if args.checkpoint_buffer else None,
                    "obs_ids": obs_ids.tolist(),
                },
                f"{run_dir}/checkpoint.pt",
            )

    progress.close()
    eval_history.append(
        (global_step, _log_eval(evaluate(actor, qf, args, device, eval_envs), writer, global_step))
    )
    if args.save_model:
        model_path = f"{run_dir}/{args.exp_name}.cleanrl_model"
        torch.save({"actor": actor.state_dict(), "qf": qf.state_dict(), "args": vars(args)}, model_path)
        print(f"model saved to {model_path}")
    envs.close()
    for env in eval_envs.values():
        env.close()
    writer.close()
    return {
        "losses": losses,
        "eval": eval_history,
        "run_dir": run_dir,
        "updates_per_second": updates_timed / update_time if update_time else 0.0,
        "env_steps_per_second": (global_step - start_step) / (time.time() - start_time),
    }


def _log_eval(results: dict, writer, global_step: int) -> dict:
    for split, r in results.items():
        writer.add_scalar(f"eval/{split}_success_rate", np.mean(r["success"]), global_step)
        writer.add_scalar(f"eval/{split}_final_distance", np.mean(r["distance"]), global_step)
    print(
        f"eval at {global_step}: "
        + ", ".join(
            f"{s} {np.mean(r['success']):.2f} ({np.mean(r['distance']):.3f} m)" for s, r in results.items()
        )
    )
    return results


BAR_FIGURES = {  # logged figure -> its name in the progress bar
    "qf_loss": "qf_loss",
    "qf1_values": "q",
    "alpha_loc": "a_loc",
    "alpha_m": "a_m",
    "location_entropy": "H_loc",
    "motion_entropy": "H_m",
}


def _progress(total: int, initial: int):
    """A tqdm bar without tqdm's remaining time: its rate mixes the fast random warm-up with training.
    The postfix `eta` is the honest one (from the first update on; the 50th update also prints it)."""
    from tqdm import tqdm

    bar = "{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}, {rate_fmt}{postfix}]"
    return tqdm(
        total=total, initial=initial, unit="step", dynamic_ncols=True, mininterval=2.0, bar_format=bar
    )


if __name__ == "__main__":
    train(parse_args())
