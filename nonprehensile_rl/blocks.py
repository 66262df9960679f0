"""Small blocks that the agents share: Mish (with a faster CPU kernel than ATen's) and the
sinusoidal embedding of the step or noise level of the diffusion and consistency motion policies,
and the Linear layers of every network (``linear``, ``Linear``, ``MLP``), whose float32 products
run through oneDNN on a CPU."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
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


def dense(t: torch.Tensor) -> torch.Tensor:
    """t (2-d) itself if it is row- or column-major, else a row-major copy: oneDNN runs any other
    layout (a column slice of a weight, an expanded gradient) in its reference kernel, several
    hundred times slower."""
    return t if t.is_contiguous() or t.t().is_contiguous() else t.contiguous()


def onednn_linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, relu: bool) -> torch.Tensor:
    """x (M, K) @ weight (N, K)^T + bias, then ReLU if relu, in one oneDNN call (a transposed
    operand is read in place)."""
    return torch.ops.mkldnn._linear_pointwise(dense(x), dense(weight), bias, "relu" if relu else "none", [], "")


class LinearFunction(torch.autograd.Function):
    """F.linear(x, weight, bias) (and ReLU after it when relu) on 2-d float32 or bf16 CPU tensors,
    every matrix product of the forward and the backward through oneDNN. Why: this build's
    float32 torch.mm calls MKL's SGEMM, which on AMD CPUs runs at less than half of oneDNN's rate
    on the update's shapes (docs/design.md); the ReLU is oneDNN's post-op, so the activation is
    never a separate pass over memory. The same function and gradient as nn.Linear + nn.ReLU:
    the backward is ReLU's (the gradient where the output is > 0) and the two products of
    Linear's, with the same operands; only the summation order inside a product may differ
    (tests/test_blocks.py)."""

    @staticmethod
    def forward(ctx, x, weight, bias, relu: bool):
        y = onednn_linear(x, weight, bias, relu)
        ctx.save_for_backward(x, weight, y if relu else None)
        ctx.relu, ctx.has_bias = relu, bias is not None
        return y

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad):
        x, weight, y = ctx.saved_tensors
        grad = dense(grad)
        if ctx.relu:
            grad = torch.ops.aten.threshold_backward(grad, y, 0)
        grad_x = grad_w = grad_b = None
        if ctx.needs_input_grad[0]:
            grad_x = onednn_linear(grad, weight.t(), None, False)  # grad @ weight
        if ctx.needs_input_grad[1]:  # grad^T @ x; bf16: ATen's own product is the faster one
            if x.dtype != torch.float32:
                grad_w = torch.mm(grad.t(), x)
            elif x.shape[1] < grad.shape[1]:  # the faster orientation of oneDNN's (measured)
                grad_w = onednn_linear(x.t(), grad.t(), None, False).t()
            else:
                grad_w = onednn_linear(grad.t(), x.t(), None, False)
        if ctx.has_bias and ctx.needs_input_grad[2]:
            grad_b = grad.sum(0)
        return grad_x, grad_w, grad_b, None


ONEDNN = torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_linear_pointwise")


def linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None, relu: bool = False) -> torch.Tensor:
    """F.linear(x, weight, bias), then F.relu if relu, on any leading dimensions of x (..., K): in
    float32 on a CPU through oneDNN (``LinearFunction``); elsewhere (bf16 autocast, where ATen's
    product is already oneDNN's and measured faster in an update than this path; a GPU; float64)
    F.linear itself."""
    dtype = x.dtype
    if x.device.type == "cpu" and torch.is_autocast_enabled("cpu"):
        dtype = torch.get_autocast_dtype("cpu")
    if not (ONEDNN and x.device.type == "cpu" and dtype == torch.float32):  # bf16: autocast's own path
        y = F.linear(x, weight, bias)
        return F.relu(y) if relu else y
    x, weight = x.to(dtype), weight.to(dtype)
    bias = None if bias is None else bias.to(dtype)
    with torch.autocast("cpu", enabled=False):
        y = LinearFunction.apply(x.reshape(-1, x.shape[-1]), weight, bias, relu)
    return y.view(*x.shape[:-1], weight.shape[0])


class Linear(nn.Linear):
    """nn.Linear whose forward is ``linear`` (the same parameters and state_dict keys)."""

    def forward(self, x):
        return linear(x, self.weight, self.bias)


class MLP(nn.Sequential):
    """nn.Sequential of Linear and ReLU layers (the same modules and state_dict keys) that runs each
    Linear followed by a ReLU as one ``linear(..., relu=True)``."""

    def forward(self, x):
        layers, i = list(self), 0
        while i < len(layers):
            layer = layers[i]
            if isinstance(layer, nn.Linear):
                relu = i + 1 < len(layers) and isinstance(layers[i + 1], nn.ReLU)
                x = linear(x, layer.weight, layer.bias, relu)
                i += 2 if relu else 1
            else:
                x = layer(x)
                i += 1
        return x
