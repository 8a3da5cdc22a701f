"""Per-image metrics: depth L1 (cm) and PSNR (kornia), on numpy arrays or torch tensors."""

from __future__ import annotations

import numpy as np
import torch
from kornia.metrics import psnr as _kn_psnr

from neslam.errors import DataError, ShapeError


def _to_tensor(x, name: str) -> torch.Tensor:
    if torch.is_tensor(x):
        return x.detach().to(torch.float64)
    try:
        return torch.as_tensor(np.asarray(x, dtype=np.float64))
    except (TypeError, ValueError):
        raise ShapeError(f"{name} must be a numeric array, got {type(x).__name__}") from None


def _same_shape(pred: torch.Tensor, ref: torch.Tensor) -> None:
    if pred.shape != ref.shape:
        raise ShapeError(f"pred and ref shapes differ: {tuple(pred.shape)} vs {tuple(ref.shape)}")


def depth_l1_cm(pred, ref, mask=None) -> float:
    """Mean ``|pred - ref|`` in cm over pixels with ``ref > 0`` and both depths finite.

    Args:
        pred, ref: depth maps in metres, same shape, e.g. ``(H, W)`` or ``(B, H, W)``.
        mask: optional bool array of the same shape; False pixels are ignored too.
    """
    p, r = _to_tensor(pred, "pred"), _to_tensor(ref, "ref")
    _same_shape(p, r)
    valid = torch.isfinite(r) & (r > 0) & torch.isfinite(p)
    if mask is not None:
        m = torch.as_tensor(np.asarray(mask.cpu() if torch.is_tensor(mask) else mask))
        if m.shape != r.shape:
            raise ShapeError(f"mask shape {tuple(m.shape)} differs from depth {tuple(r.shape)}")
        valid &= m.to(torch.bool)
    if not valid.any():
        raise DataError("depth_l1_cm: no pixel has a valid reference and prediction "
                        "(reference all zero, non-finite or masked out)")
    return float((p[valid] - r[valid]).abs().mean() * 100.0)


def _as_bchw(x: torch.Tensor) -> torch.Tensor:
    """``(H, W)`` / ``(H, W, C)`` with C in {1, 3, 4} / ``(B, C, H, W)`` -> ``(B, C, H, W)``."""
    if x.dim() == 2:
        return x[None, None]
    if x.dim() == 3 and x.shape[-1] in (1, 3, 4):
        return x.permute(2, 0, 1)[None]
    if x.dim() == 4:
        return x
    raise ShapeError(f"image must be (H, W), (H, W, C) or (B, C, H, W), got {tuple(x.shape)}")


def psnr(pred, ref, max_val: float = 1.0) -> float:
    """PSNR (dB) of ``pred`` against ``ref`` over all pixels, via ``kornia.metrics.psnr``.

    Args:
        pred, ref: same-shape images ``(H, W)``, ``(H, W, C)`` or ``(B, C, H, W)``.
        max_val: peak value (1.0 for images in [0, 1]).

    Returns:
        ``10 log10(max_val^2 / MSE)``; ``inf`` for identical images.
    """
    p, r = _to_tensor(pred, "pred"), _to_tensor(ref, "ref")
    _same_shape(p, r)
    if not (torch.isfinite(p).all() and torch.isfinite(r).all()):
        raise ShapeError("psnr inputs contain non-finite values")
    if not max_val > 0:
        raise ValueError(f"max_val must be > 0, got {max_val}")
    p, r = _as_bchw(p), _as_bchw(r)
    if torch.equal(p, r):
        return float("inf")
    return float(_kn_psnr(p, r, max_val))
