"""The chain agents' shared blocks (nonprehensile_rl.blocks)."""

from __future__ import annotations

import torch

from nonprehensile_rl.blocks import Mish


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
