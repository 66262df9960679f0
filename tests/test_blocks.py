"""The agents' shared blocks (nonprehensile_rl.blocks): the chains' Mish, every agent's oneDNN Linear."""

from __future__ import annotations

import torch
from torch import nn

from nonprehensile_rl.blocks import MLP, Linear, Mish


def test_mish_is_nn_mish_in_value_and_gradient():
    """MishFunction (one exp, derivative formed in the forward) is nn.Mish to float32
    rounding, values and gradients, over the range a layer sees and past the clamp at 20 (where
    mish(x) = x and its slope 1); in bf16 (autocast) it rounds once, as nn.Mish does; under no_grad
    it keeps nothing for a backward. gradcheck in float64 checks the hand-written derivative."""
    torch.manual_seed(0)
    x = torch.cat([torch.randn(4000) * 4, torch.tensor([-200.0, -30.0, -1.19, 0.0, 19.9, 20.0, 20.1, 50.0, 1e4])])
    a, b = x.clone().requires_grad_(True), x.clone().requires_grad_(True)
    ya, yb = Mish()(a), torch.nn.Mish()(b)
    torch.testing.assert_close(ya, yb, rtol=2e-6, atol=2e-6)
    grad = torch.randn_like(x)
    ya.backward(grad), yb.backward(grad)
    torch.testing.assert_close(a.grad, b.grad, rtol=1e-5, atol=2e-5)
    assert torch.equal(ya[-4:].detach(), x[-4:]) and torch.equal(a.grad[-3:], grad[-3:])  # x > 20: the identity
    assert torch.autograd.gradcheck(Mish(), (torch.randn(64, dtype=torch.float64) * 4).requires_grad_())
    h = x[:-1].bfloat16()  # bf16 in, bf16 out, the float32 result rounded once
    assert Mish()(h).dtype == torch.bfloat16
    torch.testing.assert_close(Mish()(h), torch.nn.Mish()(h), rtol=8e-3, atol=1e-5)
    with torch.no_grad():  # no graph, and no slope computed for it (an input that requires grad too)
        y = Mish()(a)
    assert y.grad_fn is None and torch.equal(y, ya.detach())
    assert not list(Mish().parameters())  # so the swap for nn.Mish keeps every saved model's state_dict


def _mlp_pair(sizes, last_relu=True):
    torch.manual_seed(0)
    layers = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or last_relu:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers), MLP(*layers)


def test_onednn_mlp_is_linear_and_relu_in_value_and_gradient():
    """MLP (each Linear + ReLU one oneDNN product with its post-op, the backward's products
    through oneDNN too) is nn.Sequential(Linear, ReLU, ...) to float32 rounding in values and in
    every gradient, with the same parameters and state_dict keys; under bf16 autocast (autocast's
    own Linear) bit for bit its values and gradients; a 3-d input keeps its
    leading dimensions; an input in float64 takes F.linear (gradcheck)."""
    for sizes, last_relu in (((7, 64, 128), True), ((67, 128, 128, 1), False), ((384, 128, 64), True)):
        ref, fast = _mlp_pair(sizes, last_relu)
        assert list(ref.state_dict()) == list(fast.state_dict())
        for bf16 in (False, True):
            x = torch.randn(8, 50, sizes[0], requires_grad=True)
            grads = []
            for net in (ref, fast):
                x.grad = None
                net.zero_grad()
                with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                    y = net(x)
                y.float().square().sum().backward()
                grads.append((y, x.grad.clone(), [p.grad.clone() for p in net.parameters()]))
            (ya, ga, pa), (yb, gb, pb) = grads
            assert ya.shape == yb.shape == (8, 50, sizes[-1]) and ya.dtype == yb.dtype
            if bf16:
                assert torch.equal(ya, yb) and torch.equal(ga, gb) and all(map(torch.equal, pa, pb))
            else:
                torch.testing.assert_close(yb, ya, rtol=1e-5, atol=1e-6)
                torch.testing.assert_close(gb, ga, rtol=1e-5, atol=1e-6)
                for p, q in zip(pb, pa):
                    torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-5)
    _, fast = _mlp_pair((5, 6, 3))
    x = torch.randn(4, 5, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(fast.double(), (x,))
    with torch.no_grad():  # no graph kept
        assert fast(x).grad_fn is None


def test_onednn_linear_is_nn_linear():
    """Linear (the chains' layers) is nn.Linear: the same initialisation draws, parameters and keys,
    and its output and gradients to float32 rounding, without a bias too."""
    for bias in (True, False):
        torch.manual_seed(1)
        a = nn.Linear(16, 32, bias=bias)
        torch.manual_seed(1)
        b = Linear(16, 32, bias=bias)
        assert all(map(torch.equal, a.state_dict().values(), b.state_dict().values()))
        x = torch.randn(3, 7, 16, requires_grad=True)
        ya, yb = a(x), b(x)
        torch.testing.assert_close(yb, ya, rtol=1e-5, atol=1e-6)
        (gxa, gwa), (gxb, gwb) = (torch.autograd.grad(y.square().sum(), (x, m.weight)) for y, m in ((ya, a), (yb, b)))
        torch.testing.assert_close(gxb, gxa, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(gwb, gwa, rtol=1e-5, atol=1e-5)
