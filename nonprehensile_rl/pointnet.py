"""Point-cloud backbones of the reference agents: PointNet++ and PointNet segmentation networks
in pure PyTorch, and the per-point MLP head that every actor and critic map puts on them.

A PointNet++ segmentation backbone (Qi et al. 2017; the torch_geometric example HACMan used).
Geometry (normalisation, farthest-point sampling, ball query, kNN interpolation) depends only on
the positions, so ``cloud_geometry`` computes it once per batch and every backbone of an update
(actor, critic and their targets) shares it. The fast path also runs the set-abstraction MLPs on
the real neighbours only (ragged) instead of a padded (centres, 64) grid, and the last propagation
layer on the requested object rows only; tests/test_pointnet.py proves it equal to the plain
padded path.

Shapes: an observation is ``points`` (B, 2N, 3) in metres and ``flow`` (B, 2N, 3) in metres, rows
0..N-1 the object points and N..2N-1 the background (the environment's row order); a backbone
returns one feature per object point, (B, N, F).
"""

from __future__ import annotations

import torch
from torch import nn

from nonprehensile_rl.blocks import MLP, linear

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


def mlp(sizes: tuple[int, ...], last_act: bool = True) -> MLP:
    """Linear + ReLU layers (an nn.Sequential: its state_dict keys are 0.weight, 0.bias, 2.weight, ...),
    each pair computed as one oneDNN product with its ReLU on a CPU (blocks.MLP)."""
    layers = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or last_act:
            layers.append(nn.ReLU())
    return MLP(*layers)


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
    h = linear(local, w_local) + linear(glob, w_glob, first.bias)[:, None]
    return layers[1:](h)


def is_maximum(x: torch.Tensor, maximum: torch.Tensor) -> torch.Tensor:
    """1.0 where x equals its (broadcast) maximum, else 0.0, in x's dtype: one comparison written
    straight into a float tensor (x >= maximum only where x = maximum), four times faster on CPU
    than sign(x - maximum) + 1 (three passes) or a bool mask converted afterwards, the same values."""
    return torch.ge(x, maximum, out=torch.empty_like(x))


class MaxPool(torch.autograd.Function):
    """x.amax(dim) with amax's own gradient (split evenly among tied maxima), computed without bool
    tensors: PyTorch's amax backward builds bool masks, which CPUs run far slower than bf16
    arithmetic (docs/design.md has the measurement). The same losses bit for bit;
    tests/test_pointnet.py checks value and gradient equal amax's, ties included."""

    @staticmethod
    def forward(ctx, x, dim: int):
        y = x.amax(dim, keepdim=True)
        ctx.save_for_backward(x, y)
        ctx.dim = dim
        return y.squeeze(dim)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad):
        x, y = ctx.saved_tensors
        is_max = is_maximum(x, y)
        return grad.unsqueeze(ctx.dim) / is_max.sum(ctx.dim, keepdim=True) * is_max, None


def max_pool(x: torch.Tensor, dim: int) -> torch.Tensor:
    """x.amax(dim), with a fast backward (MaxPool)."""
    return MaxPool.apply(x, dim)


class SegmentMax(torch.autograd.Function):
    """out[s] = max of the rows e of x (E, C) with segment[e] = s: the value and the gradient of
    scatter_reduce(..., "amax") (the gradient split evenly among tied maxima) with the same kind of
    backward as MaxPool: gathers and arithmetic instead of scatter_reduce's bool masks, which are slow
    on CPU (docs/design.md). Every segment must hold
    at least one row (a ball always contains its centre). Tested equal to scatter_reduce, ties included."""

    @staticmethod
    def forward(ctx, x, segment, num_segments: int):
        index = segment[:, None].expand_as(x)
        out = x.new_full((num_segments, x.shape[1]), float("-inf")).scatter_reduce(0, index, x, "amax")
        ctx.save_for_backward(x, index, out)
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad):
        x, index, out = ctx.saved_tensors
        is_max = is_maximum(x, out.gather(0, index))  # 1 where x is its segment's maximum, else 0
        count = torch.zeros_like(out).scatter_add_(0, index, is_max)
        return (grad / count).gather(0, index) * is_max, None, None


def segment_max(x: torch.Tensor, segment: torch.Tensor, num_segments: int) -> torch.Tensor:
    """x (E, C), segment (E,) int64 in [0, num_segments) -> (num_segments, C) maxima (SegmentMax)."""
    return SegmentMax.apply(x, segment, num_segments)


def farthest_point_sampling(pos: torch.Tensor, m: int) -> torch.Tensor:
    """pos (B, P, 3) -> (B, m) indices; deterministic: starts at row 0 (an object point)."""
    B, P, _ = pos.shape
    # coordinate-major (B, 3, P): a step's squared distance is then three contiguous vector
    # operations, not a reduction over a dimension of size 3 (the sampling is several times
    # faster on CPU); the same sum (dx^2 + dy^2) + dz^2, so the same centres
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
    (index_add_) is several times faster than advanced indexing's (index_put_ with accumulation) and, in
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


def cloud_geometry(points: torch.Tensor, num_object: int, net: str, ragged: bool = True) -> dict:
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
        geo = cloud_geometry(points, self.num_object, self.net, ragged=False) if geo is None else geo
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


class Head(nn.Module):
    """Per-point MLP 128-128 on a backbone feature (HACMan's map heads). The output layer always runs
    in float32, also under --bf16 autocast: Q values and motions need more than bf16's 3 digits."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.hidden, self.out = mlp((c_in, 128, 128)), nn.Linear(128, c_out)

    def forward(self, x):
        h = self.hidden(x)
        with torch.autocast(h.device.type, enabled=False):
            return linear(h.float(), self.out.weight, self.out.bias)

