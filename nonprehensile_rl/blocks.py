"""Small blocks that the diffusion and consistency motion policies share: Mish (with a faster
CPU kernel than ATen's) and the sinusoidal embedding of the step or noise level."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn


class MishFunction(torch.autograd.Function):
    """mish(x) = x tanh(softplus(x)) (Misra 2019), nn.Mish's function, from one exp: with e = e^x,
    tanh(log(1 + e)) = t = e (e + 2) / (e (e + 2) + 2); its derivative t + x sigmoid(x) (1 - t^2) is
    computed in the forward where a gradient is wanted (``slope``), so that the backward is one
    product. In float32 at least: a bf16 input under autocast is rounded once to bf16 at the end,
    and its layer keeps a float32 slope (twice what nn.Mish keeps, its bf16 input). Why:
    ATen's CPU mish evaluates exp, log1p and tanh per element and its backward all three again,
    a large share of a diffusion agent's update on a CPU without AVX-512 (docs/design.md). Equal to
    nn.Mish to float32 rounding (tests/test_blocks.py: values and gradients, also at +-20 and beyond)."""

    @staticmethod
    def forward(ctx, x, slope: bool):
        xf = x.to(torch.promote_types(x.dtype, torch.float32))  # bf16 -> float32; float64 stays
        e = xf.clamp(max=20.0).exp()  # x >= 20: t = 1 in float32, and e (e + 2) stays finite
        n = (e + 2).mul_(e)
        t = n.div_(n + 2)
        if slope:
            ctx.save_for_backward(torch.addcmul(t, xf * torch.sigmoid(xf), 1 - t * t))
        return (xf * t).to(x.dtype)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad):
        (slope,) = ctx.saved_tensors
        return (grad.to(slope.dtype) * slope).to(grad.dtype), None


class Mish(nn.Module):
    """nn.Mish through MishFunction (no parameters: a saved model loads either way); its speed-up
    is measured in docs/design.md."""

    def forward(self, x):
        # the grad mode is read here: inside Function.forward it is always off
        return MishFunction.apply(x, torch.is_grad_enabled() and x.requires_grad)


class SinusoidalPosEmb(nn.Module):
    """Transformer-style embedding of a step index or noise level: k (S,) -> (S, dim) = [sin(k w_j), cos(k w_j)]."""

    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, k):
        half = self.dim // 2
        w = torch.exp(torch.arange(half, device=k.device) * -(np.log(10000) / (half - 1)))
        return torch.cat([(k[:, None] * w).sin(), (k[:, None] * w).cos()], -1)
