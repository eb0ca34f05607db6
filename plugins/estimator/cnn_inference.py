"""The inference form of :class:`~plugins.estimator.cnn.GradientNet`: the same function,
about twice as fast on a 2-core CPU.

- Batch norms are folded into the convolutions' weights and biases.
- Tensors stay channels-last (NHWC), which oneDNN convolves fastest.
- 1×1 convolutions run as matrix products over the channel axis. PyTorch's channels-last
  1×1 path falls back to a slow im2col kernel.
- The head's concatenations are split. A 1×1 convolution of ``[up(b), a]`` equals
  ``up(W_b b) + W_a a``: bilinear upsampling is linear per channel, and its weights sum to
  one, so the bias passes through. The wide tensor is never built, and the upsampling runs
  on the narrow one.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def fold_batch_norm(conv: nn.Conv2d, bn: nn.BatchNorm2d) -> tuple[torch.Tensor, torch.Tensor]:
    """Weights and bias of the convolution that equals ``bn(conv(x))`` in eval mode."""
    scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
    weight = conv.weight * scale[:, None, None, None]
    bias = bn.bias - bn.running_mean * scale
    if conv.bias is not None:
        bias = bias + conv.bias * scale
    return weight.detach().contiguous(), bias.detach().contiguous()


def _pointwise(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    """1×1 convolution of a channels-last (N, C, H, W) tensor; weight (Cout, Cin)."""
    return F.linear(x.permute(0, 2, 3, 1), weight, bias).permute(0, 3, 1, 2)


class _Conv:
    """A folded conv → BN (→ ReLU) block, from the training net's ``nn.Sequential``."""

    def __init__(self, block: nn.Sequential):
        conv, bn = block[0], block[1]
        self.weight, self.bias = fold_batch_norm(conv, bn)
        self.relu = len(block) > 2
        self.stride, self.padding = conv.stride, conv.padding
        self.pointwise = conv.kernel_size == (1, 1) and conv.stride == (1, 1)
        if self.pointwise:
            self.weight = self.weight[:, :, 0, 0].contiguous()
        else:
            self.weight = self.weight.contiguous(memory_format=torch.channels_last)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        if self.pointwise:
            y = _pointwise(x, self.weight, self.bias)
        else:
            y = F.conv2d(x, self.weight, self.bias, self.stride, self.padding)
        return torch.relu_(y) if self.relu else y


class _Bottleneck:
    """A folded bottleneck: relu(x + expand(conv3(reduce(x))))."""

    def __init__(self, block: nn.Module):
        body = block.body
        self.layers = [_Conv(body[0:3]), _Conv(body[3:6]), _Conv(body[6:8])]

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        y = x
        for layer in self.layers:
            y = layer(y)
        return torch.relu_(y.add_(x))


class _SplitJoin:
    """``relu(conv1x1([up(deep), skip]))`` without building the concatenation."""

    def __init__(self, block: nn.Sequential, deep_channels: int):
        w, b = fold_batch_norm(block[0], block[1])
        w = w[:, :, 0, 0]
        self.deep = w[:, :deep_channels].contiguous()
        self.skip = w[:, deep_channels:].contiguous()
        self.bias = b

    def __call__(self, deep: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        up = F.interpolate(
            _pointwise(deep, self.deep, None),
            scale_factor=2,
            mode="bilinear",
            align_corners=False,
        )
        return torch.relu_(up.add_(_pointwise(skip, self.skip, self.bias)))


class FoldedGradientNet:
    """Callable (N, 8, H, W) channels-last → (N, 2, H, W), equal to the net it was built from
    (to float rounding). Built from a trained net in eval mode; holds no gradients."""

    def __init__(self, net: nn.Module):
        net = net.eval()
        with torch.no_grad():
            self.stem = _Conv(net.stem)
            self.stage1 = [_Conv(net.stage1[0])] + [_Bottleneck(b) for b in net.stage1[1:]]
            self.stage3 = [_Conv(net.stage3[0])] + [_Bottleneck(b) for b in net.stage3[1:]]
            c3 = net.stage3[0][0].out_channels
            half = net.head_half[0][0].out_channels
            self.join_half, self.conv_half = (
                _SplitJoin(net.head_half[0], c3),
                _Conv(net.head_half[1]),
            )
            self.join_full, self.conv_full = (
                _SplitJoin(net.head_full[0], half),
                _Conv(net.head_full[1]),
            )
            self.out_w = net.out.weight[:, :, 0, 0].detach().contiguous()
            self.out_b = net.out.bias.detach().contiguous()

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        s = self.stem(x)
        a = s
        for layer in self.stage1:
            a = layer(a)
        b = a
        for layer in self.stage3:
            b = layer(b)
        h = self.conv_half(self.join_half(b, a))
        h = self.conv_full(self.join_full(h, s))
        return _pointwise(h, self.out_w, self.out_b)
