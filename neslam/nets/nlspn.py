"""Non-local spatial propagation (NLSPN, Park et al. ECCV 2020) with confidence gating.

Each pixel is repeatedly replaced by a convex combination of itself and K neighbours at
learned (non-local) offsets. A neighbour's weight is scaled by its confidence ``gamma``, so
unreliable values do not spread; measured pixels can be re-anchored to the sensor depth
after every step so they pin the propagation. The weights are non-negative and sum to one:
a propagated depth (or standard deviation) stays positive and within the range of its
inputs, which is what keeps NaN and negative depths out of the output.

Shapes: ``B`` batch, ``C`` propagated channels, ``K`` neighbours, ``(H, W)`` image.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from neslam.errors import ShapeError


def neighbour_offsets(k: int = 8, dilation: int = 1) -> torch.Tensor:
    """Base offsets ``(K, 2)`` as ``(dx, dy)`` pixels: the 3x3 ring (k=8) or the 4-ring (k=4)."""
    if k == 8:
        ring = [(-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)]
    elif k == 4:
        ring = [(0, -1), (-1, 0), (1, 0), (0, 1)]
    else:
        raise ShapeError(f"neighbours must be 4 or 8, got {k}")
    return torch.tensor(ring, dtype=torch.float32) * float(dilation)


def sampling_grid(offsets: torch.Tensor) -> torch.Tensor:
    """``(B, K, 2, H, W)`` pixel offsets ``(dx, dy)`` -> grid_sample grid ``(B, K*H, W, 2)``."""
    B, K, two, H, W = offsets.shape
    if two != 2:
        raise ShapeError(f"offsets must be (B, K, 2, H, W), got {tuple(offsets.shape)}")
    ys = torch.arange(H, device=offsets.device, dtype=offsets.dtype).view(H, 1)
    xs = torch.arange(W, device=offsets.device, dtype=offsets.dtype).view(1, W)
    # align_corners=True maps -1/1 to the centres of the first/last pixel
    gx = (xs + offsets[:, :, 0]) * (2.0 / max(W - 1, 1)) - 1.0
    gy = (ys + offsets[:, :, 1]) * (2.0 / max(H - 1, 1)) - 1.0
    return torch.stack([gx, gy], dim=-1).reshape(B, K * H, W, 2)


def sample_grid(x: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """Bilinear samples ``(B, C, K, H, W)`` of ``x (B, C, H, W)`` on a :func:`sampling_grid`.

    Outside the image the border value is used, so edge pixels see a replicated (not zero)
    neighbour.
    """
    B, C, H, W = x.shape
    if grid.shape[0] != B or grid.shape[2] != W or grid.shape[1] % H:
        raise ShapeError(f"grid {tuple(grid.shape)} does not fit input {tuple(x.shape)}")
    out = F.grid_sample(x, grid, mode="bilinear", padding_mode="border", align_corners=True)
    return out.view(B, C, grid.shape[1] // H, H, W)


def sample_at_offsets(x: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """Samples ``(B, C, K, H, W)`` of ``x (B, C, H, W)`` at ``pixel + offsets (B, K, 2, H, W)``."""
    B, C, H, W = x.shape
    if offsets.shape[0] != B or offsets.shape[-2:] != (H, W):
        raise ShapeError(f"offsets {tuple(offsets.shape)} do not fit input {tuple(x.shape)}")
    return sample_grid(x, sampling_grid(offsets))


def gated_affinity(
    logits: torch.Tensor, confidence: torch.Tensor, offsets: torch.Tensor, eps: float = 1e-6
) -> torch.Tensor:
    """Convex propagation weights ``(B, K+1, H, W)``; channel 0 is the pixel itself.

    Args:
        logits: ``(B, K+1, H, W)`` raw affinities (channel 0: centre).
        confidence: ``(B, 1, H, W)`` gamma in [0, 1]; scales each term by the confidence of
            the pixel it comes from.
        offsets: ``(B, K, 2, H, W)`` neighbour offsets in pixels.

    When every term is ~0 (nothing trusted nearby) the pixel keeps its value.
    """
    B, K1, H, W = logits.shape
    if confidence.shape != (B, 1, H, W):
        raise ShapeError(f"confidence must be {(B, 1, H, W)}, got {tuple(confidence.shape)}")
    if offsets.shape[1] != K1 - 1:
        raise ShapeError(f"{K1 - 1} neighbour logits but {offsets.shape[1]} offsets")
    conf_nb = sample_at_offsets(confidence, offsets)[:, 0]  # (B, K, H, W)
    conf = torch.cat([confidence, conf_nb], dim=1)
    w = torch.sigmoid(logits) * conf
    a_nb = w[:, 1:] / w.sum(1, keepdim=True).clamp_min(eps)
    a_centre = 1.0 - a_nb.sum(1, keepdim=True)
    return torch.cat([a_centre, a_nb], dim=1)


def propagate(
    x: torch.Tensor,
    weights: torch.Tensor,
    offsets: torch.Tensor,
    iterations: int,
    anchor: torch.Tensor | None = None,
    anchor_weight: torch.Tensor | None = None,
) -> torch.Tensor:
    """Run ``iterations`` propagation steps on ``x (B, C, H, W)``.

    Args:
        weights: ``(B, K+1, H, W)`` from :func:`gated_affinity` (channel 0 = centre).
        offsets: ``(B, K, 2, H, W)`` pixels.
        anchor: ``(B, C, H, W)`` values re-injected after every step (the sensor depth).
        anchor_weight: ``(B, C, H, W)`` in [0, 1]; 0 where there is no measurement.
    """
    if iterations < 0:
        raise ShapeError(f"iterations must be >= 0, got {iterations}")
    if (anchor is None) != (anchor_weight is None):
        raise ShapeError("anchor and anchor_weight must be given together")
    if iterations == 0:
        return x
    grid = sampling_grid(offsets)  # the offsets do not change between steps
    w_c = weights[:, None, 0]  # (B, 1, H, W)
    w_nb = weights[:, None, 1:]  # (B, 1, K, H, W)
    for _ in range(iterations):
        x = w_c * x + (w_nb * sample_grid(x, grid)).sum(2)
        if anchor is not None:
            x = x + anchor_weight * (anchor - x)
    return x


class NLSPN(nn.Module):
    """Confidence-gated non-local propagation of depth and its standard deviation.

    The module owns only the fixed ring of base offsets; affinities, offset residuals,
    confidence and anchor weights come from the network's guidance head.
    """

    def __init__(self, neighbours: int = 8, iterations: int = 6, dilation: int = 1):
        super().__init__()
        self.iterations = iterations
        self.register_buffer("base", neighbour_offsets(neighbours, dilation), persistent=False)

    @property
    def neighbours(self) -> int:
        return self.base.shape[0]

    def offsets(self, residual: torch.Tensor) -> torch.Tensor:
        """``(B, 2K, H, W)`` learned residuals -> ``(B, K, 2, H, W)`` offsets in pixels."""
        B, _, H, W = residual.shape
        return self.base.view(1, -1, 2, 1, 1) + residual.view(B, self.neighbours, 2, H, W)

    def forward(
        self,
        depth: torch.Tensor,
        std: torch.Tensor,
        logits: torch.Tensor,
        offset_residual: torch.Tensor,
        confidence: torch.Tensor,
        measured: torch.Tensor | None = None,
        anchor_weight: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Refine ``depth, std (B, 1, H, W)``; ``measured`` is the sensor depth (0 = none)."""
        off = self.offsets(offset_residual)
        w = gated_affinity(logits, confidence, off)
        x = torch.cat([depth, std], dim=1)
        anchor = aw = None
        if measured is not None:
            if anchor_weight is None:
                anchor_weight = torch.ones_like(measured)
            aw_d = anchor_weight * (measured > 0).to(measured.dtype)
            anchor = torch.cat([measured, torch.zeros_like(std)], dim=1)
            # S is never anchored: the sensor says nothing about the prediction's spread
            aw = torch.cat([aw_d, torch.zeros_like(std)], dim=1)
        out = propagate(x, w, off, self.iterations, anchor, aw)
        return out[:, :1], out[:, 1:]
