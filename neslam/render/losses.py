"""Mapping and tracking losses of NeSLAM (Sec. III-E), as pure tensor functions."""

from __future__ import annotations

import contextlib

import torch

from neslam.errors import ShapeError
from neslam.field.grids import twice_differentiable


def _valid_depth(d: torch.Tensor) -> torch.Tensor:
    return torch.isfinite(d) & (d > 0)


def _check_same(name: str, *tensors: torch.Tensor) -> None:
    shape = tensors[0].shape
    if any(t.shape != shape for t in tensors):
        raise ShapeError(f"{name}: all inputs must share one shape, got "
                         f"{[tuple(t.shape) for t in tensors]}")


def depth_nll_loss(
    d_hat: torch.Tensor,
    var_hat: torch.Tensor,
    d: torch.Tensor,
    s: torch.Tensor,
    masked: bool = True,
    eps: float = 1e-6,
    var_floor: float = 0.0,
) -> torch.Tensor:
    """Mapping depth loss ``mean[log S_hat^2 + (D_hat - D)^2 / S_hat^2]`` (Gaussian NLL).

    All inputs ``(P,)``: rendered depth and variance, target depth ``D`` (0/NaN = missing) and
    its std ``S``. With ``masked``, only pixels with ``|D_hat - D| > S`` or ``S_hat > S`` count
    (the paper's condition; it stops the variance collapsing where the fit is already within
    the prior's noise). The paper's text drops the square of the residual; the NLL needs it.
    The sum is divided by the number of valid pixels, so converged pixels weigh zero.
    ``var_floor`` bounds the variance inside the NLL only: the mask still compares the
    rendered ``S_hat`` itself with ``S`` (a floor above ``S`` would keep every pixel in).
    """
    _check_same("depth_nll_loss", d_hat, var_hat, d, s)
    valid = _valid_depth(d) & torch.isfinite(s)
    var_raw = var_hat.clamp_min(0) + eps
    var = var_raw.clamp_min(var_floor) if var_floor > 0 else var_raw
    err = d_hat - torch.where(valid, d, d_hat)
    nll = torch.log(var) + err ** 2 / var
    use = valid
    if masked:
        use = valid & ((err.abs() > s) | (var_raw.sqrt() > s))
    n = valid.sum().clamp_min(1)
    return torch.where(use, nll, torch.zeros_like(nll)).sum() / n


def uncertainty_depth_loss(
    d: torch.Tensor,
    d_hat_c: torch.Tensor,
    var_c: torch.Tensor,
    d_hat_f: torch.Tensor,
    var_f: torch.Tensor,
    eps: float = 1e-3,
    detach_std: bool = True,
) -> torch.Tensor:
    """Tracking loss ``L_D_v = mean[|D - D_c| / S_c + |D - D_f| / S_f]`` over valid pixels.

    ``S = sqrt(var) + eps``; ``detach_std`` (as NICE-SLAM) makes S a weight only, so the pose
    cannot lower the loss by blurring the render.
    """
    _check_same("uncertainty_depth_loss", d, d_hat_c, var_c, d_hat_f, var_f)
    valid = _valid_depth(d)
    s_c = var_c.clamp_min(0).sqrt() + eps
    s_f = var_f.clamp_min(0).sqrt() + eps
    if detach_std:
        s_c, s_f = s_c.detach(), s_f.detach()
    target = torch.where(valid, d, torch.zeros_like(d))
    per = (target - d_hat_c).abs() / s_c + (target - d_hat_f).abs() / s_f
    return torch.where(valid, per, torch.zeros_like(per)).sum() / valid.sum().clamp_min(1)


def color_l1(
    pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """Mean absolute colour error over ``(P, 3)`` (optionally only where ``mask`` ``(P,)``)."""
    _check_same("color_l1", pred, target)
    err = (pred - target).abs().mean(-1)
    if mask is None:
        return err.mean()
    m = mask.to(err.dtype)
    return (err * m).sum() / m.sum().clamp_min(1)


def sdf_gradient(field, x: torch.Tensor, create_graph: bool = True) -> torch.Tensor:
    """``(N, 3)`` spatial gradient of the fine SDF at ``x`` ``(N, 3)``."""
    x = x.detach().requires_grad_(True)
    second = twice_differentiable() if create_graph else contextlib.nullcontext()
    with torch.enable_grad(), second:
        s = field.sdf(x)
        (g,) = torch.autograd.grad(s.sum(), x, create_graph=create_graph)
    return g


def eikonal_loss(field, x: torch.Tensor) -> torch.Tensor:
    """``mean (||grad s(x)|| - 1)^2`` at points ``x`` ``(N, 3)``.

    Use near-surface points inside the bounds: the decoded SDF is truncated, so its gradient
    legitimately vanishes far from surfaces and outside the grids.
    """
    g = sdf_gradient(field, x, create_graph=True)
    return ((g.norm(dim=-1) - 1.0) ** 2).mean()
