"""The paper's CNN gradient model, shrunk for 2 CPU cores: ResNet-50-style bottleneck stages.

Input (8 channels): the raw image and its difference to the no-contact background (RGB, /255)
and the pixel position (x, y in [0, 1]). A stem at full resolution; stage "1" (ResNet-50's
conv2_x: two bottlenecks) at 1/2 and stage "3" (conv4_x: two bottlenecks) at 1/4 resolution,
each entered by a 2×2 stride-2 convolution; a U-shaped regression head upsamples back, joins
the skip features, and outputs (gx, gy) in px/px at input resolution.

What was shrunk (ResNet-50 → here): widths 256 / 1024 → 48 / 96 channels (bottleneck 12 / 24),
3 / 6 blocks → 2 / 2, no conv3_x / conv5_x stages, no pretrained weights (none can be had).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from cell.errors import EstimationError
from plugins.estimator.cnn_inference import PRECISIONS, FoldedGradientNet
from plugins.estimator.gradient_models import (
    GradientModel,
    load_module,
    save_module,
    torch_threads,
)


class Bottleneck(nn.Module):
    """1×1 reduce → 3×3 → 1×1 expand, batch-normalised, with an identity shortcut."""

    def __init__(self, channels: int, bottleneck: int):
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(channels, bottleneck, 1, bias=False),
            nn.BatchNorm2d(bottleneck),
            nn.ReLU(inplace=True),
            nn.Conv2d(bottleneck, bottleneck, 3, padding=1, bias=False),
            nn.BatchNorm2d(bottleneck),
            nn.ReLU(inplace=True),
            nn.Conv2d(bottleneck, channels, 1, bias=False),
            nn.BatchNorm2d(channels),
        )
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.relu(x + self.body(x))


def _conv(cin: int, cout: int, k: int, stride: int = 1) -> nn.Sequential:
    pad = (k - 1) // 2 if stride == 1 else 0
    return nn.Sequential(
        nn.Conv2d(cin, cout, k, stride=stride, padding=pad, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class GradientNet(nn.Module):
    """(N, 8, H, W) → (N, 2, H, W); H and W must be multiples of 4."""

    def __init__(self, stem: int = 24, c1: int = 48, c3: int = 96):
        super().__init__()
        self.stem = _conv(8, stem, 3)
        self.stage1 = nn.Sequential(
            _conv(stem, c1, 2, 2), Bottleneck(c1, c1 // 4), Bottleneck(c1, c1 // 4)
        )
        self.stage3 = nn.Sequential(
            _conv(c1, c3, 2, 2), Bottleneck(c3, c3 // 4), Bottleneck(c3, c3 // 4)
        )
        self.up = nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False)
        self.head_half = nn.Sequential(_conv(c3 + c1, 32, 1), _conv(32, 32, 3))
        self.head_full = nn.Sequential(_conv(32 + stem, 16, 1), _conv(16, 16, 3))
        self.out = nn.Conv2d(16, 2, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = self.stem(x)
        a = self.stage1(s)
        b = self.stage3(a)
        h = self.head_half(torch.cat([self.up(b), a], dim=1))
        h = self.head_full(torch.cat([self.up(h), s], dim=1))
        return self.out(h)


def cnn_input(image: np.ndarray, background: np.ndarray) -> torch.Tensor:
    """(1, 8, H, W) float32 in channels-last memory: raw RGB, RGB minus background, x, y
    (RGB / 255, positions in [0, 1])."""
    h, w = image.shape[:2]
    chans = np.empty((h, w, 8), np.float32)
    np.divide(image, np.float32(255.0), out=chans[..., 0:3], dtype=np.float32)
    np.divide(background, np.float32(255.0), out=chans[..., 3:6], dtype=np.float32)
    np.subtract(chans[..., 0:3], chans[..., 3:6], out=chans[..., 3:6])
    chans[..., 6] = (np.arange(w, dtype=np.float32) / np.float32(w - 1))[None, :]
    chans[..., 7] = (np.arange(h, dtype=np.float32) / np.float32(h - 1))[:, None]
    return torch.from_numpy(chans)[None].permute(0, 3, 1, 2)  # a view, no copy


class CNNGradientModel(GradientModel):
    """The shrunk ResNet-style network behind the :class:`GradientModel` interface."""

    name = "cnn"

    def __init__(self, net: GradientNet | None = None):
        self.net = (net or GradientNet()).eval()
        self._inference: dict[str, FoldedGradientNet] = {}

    def inference_net(self) -> FoldedGradientNet:
        """The network's inference form (:mod:`plugins.estimator.cnn_inference`) in
        :attr:`precision`, built once per precision."""
        if self.precision not in PRECISIONS:
            raise EstimationError(
                f"CNN precision must be one of {sorted(PRECISIONS)}, got {self.precision!r}"
            )
        if self.precision not in self._inference:
            self._inference[self.precision] = FoldedGradientNet(
                self.net, PRECISIONS[self.precision]
            )
        return self._inference[self.precision]

    def predict(self, image, background):
        self.check_pair(image, background)
        h, w = image.shape[:2]
        if h % 4 or w % 4:
            raise EstimationError(f"CNN input must be a multiple of 4 pixels, got {h}×{w}")
        torch_threads(self.threads)
        with torch.inference_mode():
            out = self.inference_net().gradients(image, background)[0].contiguous().numpy()
        return out[0].astype(np.float64), out[1].astype(np.float64)

    def save(self, path: Path) -> None:
        save_module(self.net, path)

    @classmethod
    def load(cls, path: Path) -> CNNGradientModel:
        return cls(load_module(GradientNet(), path, "CNN"))
