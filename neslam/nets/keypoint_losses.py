"""Training losses of the keypoint network.

* :func:`detector_loss` is the paper's L_p: 65-way cross-entropy over the 8x8 cells.
* :func:`descriptor_loss` is SuperPoint's hinge loss over all cell pairs of two
  homography-related images.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from neslam.errors import ShapeError
from neslam.nets.keypoint_net import CELL


def cell_mask(pixel_mask: torch.Tensor, min_fraction: float = 1.0) -> torch.Tensor:
    """Pixel validity ``(B, 1|-, H, W)`` to cell validity ``(B, H/8, W/8)`` bool.

    A cell counts when at least ``min_fraction`` of its pixels are valid: a cell that is
    half outside a warped image cannot say "no keypoint here" with any authority.
    """
    m = pixel_mask.float()
    if m.dim() == 3:
        m = m[:, None]
    frac = F.avg_pool2d(m, CELL, CELL)[:, 0]
    return frac >= min_fraction - 1e-6


def detector_loss(
    logits: torch.Tensor, labels: torch.Tensor, valid: torch.Tensor | None = None
) -> torch.Tensor:
    """L_p = mean over cells of ``-log softmax(x_hw)[label_hw]``.

    Args:
        logits: ``(B, 65, Hc, Wc)``.
        labels: ``(B, Hc, Wc)`` long in [0, 64] (64 = dustbin).
        valid: optional ``(B, Hc, Wc)`` bool; invalid cells do not count.
    """
    if logits.dim() != 4 or logits.shape[1] != CELL * CELL + 1:
        raise ShapeError(f"logits must be (B, 65, Hc, Wc), got {tuple(logits.shape)}")
    if labels.shape != logits.shape[:1] + logits.shape[2:]:
        raise ShapeError(f"labels {tuple(labels.shape)} do not match logits {logits.shape}")
    ce = F.cross_entropy(logits, labels, reduction="none")
    if valid is None:
        return ce.mean()
    v = valid.to(ce.dtype)
    return (ce * v).sum() / v.sum().clamp(min=1.0)


def _cell_centres(Hc: int, Wc: int, device, dtype) -> torch.Tensor:
    v, u = torch.meshgrid(torch.arange(Hc, device=device, dtype=dtype),
                          torch.arange(Wc, device=device, dtype=dtype), indexing="ij")
    return torch.stack([u, v], -1).reshape(-1, 2) * CELL + (CELL - 1) / 2.0


def descriptor_loss(
    desc_a: torch.Tensor,
    desc_b: torch.Tensor,
    H_ab: torch.Tensor,
    valid_b: torch.Tensor | None = None,
    pos_margin: float = 1.0,
    neg_margin: float = 0.2,
    lambda_pos: float = 250.0,
) -> torch.Tensor:
    """SuperPoint descriptor hinge loss between images a and b = warp(a, H_ab).

    Cells (a_i, b_j) correspond when a_i's centre warped by ``H_ab`` lands within 8 px of
    b_j's centre. Positives are pulled above ``pos_margin`` cosine, the rest pushed below
    ``neg_margin``; ``lambda_pos`` balances the few positives against the many negatives.

    Args:
        desc_a, desc_b: ``(B, D, Hc, Wc)`` unit descriptors.
        H_ab: ``(B, 3, 3)`` homographies from a's pixels to b's pixels.
        valid_b: optional ``(B, Hc, Wc)`` bool of b cells that came from inside a.
    """
    from kornia.geometry.linalg import transform_points

    B, D, Hc, Wc = desc_a.shape
    c = _cell_centres(Hc, Wc, desc_a.device, desc_a.dtype)  # (N, 2)
    wa = transform_points(H_ab, c[None].expand(B, -1, -1))  # (B, N, 2)
    dist = torch.cdist(wa, c[None].expand(B, -1, -1))  # (B, Na, Nb)
    s = (dist <= CELL - 0.5).to(desc_a.dtype)
    dot = torch.einsum("bdn,bdm->bnm", desc_a.flatten(2), desc_b.flatten(2))
    pos = lambda_pos * s * F.relu(pos_margin - dot)
    neg = (1 - s) * F.relu(dot - neg_margin)
    loss = pos + neg
    if valid_b is not None:
        w = valid_b.flatten(1).to(loss.dtype)[:, None, :]
        return (loss * w).sum() / (w.sum() * loss.shape[1]).clamp(min=1.0)
    return loss.mean()
