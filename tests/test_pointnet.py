"""The point-cloud backbones of nonprehensile_rl: the fast path equals the plain one, the pooling
and indexing kernels equal PyTorch's own operations (values and gradients), and the network is
HACMan's PointNet++."""

from __future__ import annotations

import pytest
import torch
from conftest import AGENT_TEST_POINTS

from nonprehensile_rl import pointnet

N = AGENT_TEST_POINTS


# ----------------------------------------------------------------------------------- the network
@pytest.mark.slow
@pytest.mark.parametrize("net", ["paper", "small", "tiny"])
def test_fast_backbone_equals_plain_backbone(net):
    """The fast path (shared geometry, ragged ball query, last layer on the requested rows only)
    gives the plain padded path's features and gradients."""
    torch.manual_seed(0)
    backbone = pointnet.Backbone(net, N)
    points = torch.rand(3, 2 * N, 3) * torch.tensor([0.45, 0.54, 0.1]) + torch.tensor([0.275, -0.27, 0.06])
    points[:, :N] = points[:, :N] * 0.2 + 0.4  # a compact object among the background
    points[:, N - 5 : N] = points[:, :5]  # padding by repetition, as the env does
    flow = torch.zeros_like(points)
    flow[:, :N] = torch.randn(3, N, 3) * 0.1
    plain = backbone(points, flow)  # geometry computed inside, padded neighbourhoods, every row
    geo = pointnet.cloud_geometry(points, N, net)
    fast = backbone(points, flow, geo)
    assert plain.shape == fast.shape == (3, N, backbone.feature_dim)
    torch.testing.assert_close(fast, plain, rtol=1e-5, atol=1e-6)
    rows = torch.randint(0, N, (3, 4))
    torch.testing.assert_close(
        backbone(points, flow, geo, rows=rows), pointnet.gather(plain, rows), rtol=1e-5, atol=1e-6
    )
    grads = []
    for g in (None, geo):
        backbone.zero_grad()
        (backbone(points, flow, g) ** 2).sum().backward()
        grads.append(torch.cat([p.grad.flatten() for p in backbone.parameters()]))
    torch.testing.assert_close(grads[1], grads[0], rtol=1e-4, atol=1e-5)



def test_paper_backbone_has_hacmans_size():
    assert 1.3e6 < sum(p.numel() for p in pointnet.Backbone("paper", 400).parameters()) < 1.45e6



def test_backbones_are_hacmans():
    """PointNet++ as HACMan's (SA radii 0.2 / 0.4, sampling ratios 0.2 / 0.25, 3-NN interpolation),
    positions normalised per sample (centred, max |coordinate| 1) with the flow in the same units and
    the object mask from the row order."""
    assert (pointnet.SA_RADII, pointnet.SA_RATIOS, pointnet.KNN) == ((0.2, 0.4), (0.2, 0.25), 3)
    torch.manual_seed(0)
    points = torch.rand(3, 2 * N, 3) * torch.tensor([[[0.4]], [[0.2]], [[0.1]]]) + torch.tensor([0.4, -0.1, 0.06])
    flow = torch.randn(3, 2 * N, 3) * 0.05
    pos, x = pointnet.normalise(points, flow, N)
    torch.testing.assert_close(pos.mean(1), torch.zeros(3, 3), rtol=0, atol=1e-6)
    torch.testing.assert_close(pos.abs().amax(dim=(1, 2)), torch.ones(3))
    scale = (points - points.mean(1, keepdim=True)).abs().amax(dim=(1, 2), keepdim=True)
    torch.testing.assert_close(x[..., 1:], flow / scale)
    assert torch.all(x[:, :N, 0] == 1) and torch.all(x[:, N:, 0] == 0)



@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_max_pool_is_amax_with_amax_gradient_ties_included(dtype):
    """The fast pool of the backbones is x.amax(dim) in value and gradient, bit for bit, also where
    several rows tie for the maximum (the gradient is split evenly among them, as amax's)."""
    torch.manual_seed(0)
    x = torch.relu(torch.randn(4, 50, 16)).to(dtype)
    x[:, 10:13, :4] = x[:, :, :4].amax(1, keepdim=True) + 1  # a three-way tie for the maximum
    grad = torch.randn(4, 16).to(dtype)
    a, b = x.clone().requires_grad_(True), x.clone().requires_grad_(True)
    ya, yb = pointnet.max_pool(a, 1), b.amax(1)
    assert torch.equal(ya, yb)
    ya.backward(grad), yb.backward(grad)
    assert torch.equal(a.grad, b.grad)
    assert torch.equal(a.grad[:, 10, :4], grad[:, :4] / 3)



@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_segment_max_is_scatter_reduce_amax_with_its_gradient_ties_included(dtype):
    """The set-abstraction pool over a ball's neighbours (ragged edges) is scatter_reduce(amax) in
    value and gradient, bit for bit, also where several neighbours tie for a segment's maximum."""
    torch.manual_seed(0)
    segment = torch.sort(torch.randint(0, 7, (60,)))[0]
    segment[:7] = torch.arange(7)  # every segment holds at least one row, as every ball its centre
    segment = torch.sort(segment)[0]
    x = torch.relu(torch.randn(60, 16)).to(dtype)
    first = (segment == 3).nonzero()[0, 0]
    x[first : first + 2, :4] = x[segment == 3, :4].amax(0) + 1  # a tie for segment 3's maximum
    grad = torch.randn(7, 16).to(dtype)
    a, b = x.clone().requires_grad_(True), x.clone().requires_grad_(True)
    ya = pointnet.segment_max(a, segment, 7)
    index = segment[:, None].expand_as(b)
    yb = torch.full((7, 16), float("-inf"), dtype=dtype).scatter_reduce(0, index, b, "amax")
    assert torch.equal(ya, yb)
    ya.backward(grad), yb.backward(grad)
    assert torch.equal(a.grad, b.grad)
    assert torch.equal(a.grad[first, :4], grad[3, :4] / 2)



def test_ball_query_is_the_first_max_neighbours_within_the_radius():
    """The edge-list ball query equals its definition on a (B, M, P) mask, the first MAX_NEIGHBOURS
    source points in index order within the radius, also where the cap binds (a dense cluster)."""
    torch.manual_seed(0)
    src = torch.rand(3, 300, 3)
    src[1, 50:200] = src[1, 0] + 0.01 * torch.randn(150, 3)  # 151 points within 0.1 of point 0
    ctr = pointnet.gather(src, pointnet.farthest_point_sampling(src, 40))
    within = torch.cdist(ctr, src) <= 0.1
    keep = within & (within.cumsum(-1) <= pointnet.MAX_NEIGHBOURS)
    b, m, n = pointnet.ball_query(ctr, src, 0.1)
    assert (torch.bincount(b * 40 + m).max() == pointnet.MAX_NEIGHBOURS) and within.sum(-1).max() > 100
    for got, want in zip((b, m, n), keep.nonzero(as_tuple=True)):
        assert torch.equal(got, want)



def test_farthest_point_sampling_follows_its_definition():
    """Each centre is the point farthest from the centres before it (squared distance written as
    ((p - c) ** 2).sum(-1)); the first is row 0."""
    torch.manual_seed(0)
    pos = torch.rand(4, 120, 3)
    got = pointnet.farthest_point_sampling(pos, 30)
    dist = torch.full((4, 120), float("inf"))
    far = torch.zeros(4, dtype=torch.long)
    for j in range(30):
        assert torch.equal(got[:, j], far)
        dist = torch.minimum(dist, ((pos - pos[torch.arange(4), far][:, None]) ** 2).sum(-1))
        far = dist.argmax(-1)



def test_take_rows_and_gather_are_advanced_indexing():
    """take_rows and gather give x[b, p] exactly, with its gradient (float32) and, in bf16, a gradient
    at least as close to the float64 sum as advanced indexing's own."""
    torch.manual_seed(0)
    B, P, C, E = 4, 30, 8, 500
    b, p = torch.randint(0, B, (E,)), torch.randint(0, P, (E,))  # rows gathered many times, as a ball's
    idx = torch.randint(0, P, (B, 7, 3))
    g = torch.randn(E, C)
    want = torch.zeros(B * P, C, dtype=torch.float64).index_add_(0, b * P + p, g.double()).view(B, P, C)
    errors = []
    for dtype in (torch.float32, torch.bfloat16):
        x = torch.randn(B, P, C).to(dtype).requires_grad_()
        got = pointnet.take_rows(x, b * P + p)
        assert torch.equal(got, x[b, p])
        assert torch.equal(pointnet.gather(x, idx), x[torch.arange(B)[:, None, None], idx])
        grads = []
        for out in (got, x[b, p]):
            x.grad = None
            out.backward(g.to(dtype))
            grads.append(x.grad.double())
        if dtype == torch.float32:
            assert torch.equal(grads[0], grads[1])
        else:
            errors = [(grad - want).abs().max() for grad in grads]
    assert errors[0] <= errors[1]
