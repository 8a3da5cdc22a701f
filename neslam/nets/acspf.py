"""ACSPF-style context module (Cheng et al., CSPN, TPAMI 2019) at the encoder bottleneck.

Two pyramids see the scene at several extents: CSPP pools to a few fixed grids and learns
the pooling with a convolution (instead of PSPNet's plain average), ASPP uses dilated
convolutions. CFF (convolutional feature fusion) mixes all branches back to the input width,
added as a residual so an untrained module starts close to the identity.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


def conv_bn_relu(cin: int, cout: int, k: int = 3, dilation: int = 1) -> nn.Sequential:
    """``(B, cin, H, W) -> (B, cout, H, W)``: conv (same padding), BN, ReLU."""
    pad = dilation * (k // 2)
    return nn.Sequential(
        nn.Conv2d(cin, cout, k, padding=pad, dilation=dilation, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class CSPP(nn.Module):
    """Convolutional spatial pyramid pooling: ``(B, C, H, W) -> (B, len(bins) * Cb, H, W)``."""

    def __init__(self, channels: int, branch: int, bins: tuple[int, ...] = (1, 2, 4)):
        super().__init__()
        self.bins = bins
        self.branches = nn.ModuleList(conv_bn_relu(channels, branch, k=1) for _ in bins)
        self.pool_convs = nn.ModuleList(
            # depthwise 3x3 on the pooled grid: the "convolutional" part of the pooling
            nn.Conv2d(channels, channels, 3, padding=1, groups=channels, bias=False)
            for _ in bins
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        H, W = x.shape[-2:]
        outs = []
        for b, pconv, proj in zip(self.bins, self.pool_convs, self.branches):
            p = F.adaptive_avg_pool2d(x, (min(b, H), min(b, W)))
            p = proj(pconv(p) + p)
            outs.append(F.interpolate(p, size=(H, W), mode="bilinear", align_corners=False))
        return torch.cat(outs, dim=1)


class ASPP(nn.Module):
    """Atrous spatial pyramid: ``(B, C, H, W) -> (B, len(dilations) * Cb, H, W)``."""

    def __init__(self, channels: int, branch: int, dilations: tuple[int, ...] = (1, 2, 4)):
        super().__init__()
        self.branches = nn.ModuleList(
            conv_bn_relu(channels, branch, k=1 if d == 1 else 3, dilation=d) for d in dilations
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.cat([b(x) for b in self.branches], dim=1)


class ACSPF(nn.Module):
    """CSPP + ASPP + CFF: ``(B, C, H, W) -> (B, C, H, W)``, any ``H, W >= 1``."""

    def __init__(self, channels: int, branch: int | None = None):
        super().__init__()
        branch = branch or max(channels // 4, 8)
        self.cspp = CSPP(channels, branch)
        self.aspp = ASPP(channels, branch)
        self.fuse = nn.Sequential(
            conv_bn_relu(6 * branch, channels, k=1),
            nn.Conv2d(channels, channels, 3, padding=1, bias=False),
            nn.BatchNorm2d(channels),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        ctx = torch.cat([self.cspp(x), self.aspp(x)], dim=1)
        return F.relu(x + self.fuse(ctx))
