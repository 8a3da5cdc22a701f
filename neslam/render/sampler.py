"""Depth-guided sampling of ray distances (NeSLAM Sec. III-C, "Depth Guided Sampling").

``n_strat`` stratified samples in ``[near, far]`` plus ``n_surface`` samples from the depth prior
``N(D, S^2)`` clamped to ``[near, far]``. Rays whose prior is missing (``D <= 0`` or NaN) draw
their surface samples from the rendered prior ``N(D_f, S_f^2)`` when one is given, else from a
second stratified set, so every ray keeps ``K = n_strat + n_surface`` sorted samples.
"""

from __future__ import annotations

import math

import torch

from neslam.errors import ShapeError


def _as_rays(v, n: int, like: torch.Tensor, name: str) -> torch.Tensor:
    v = torch.as_tensor(v, dtype=like.dtype, device=like.device)
    if v.dim() == 0:
        v = v.expand(n)
    if v.shape != (n,):
        raise ShapeError(f"{name} must be a scalar or ({n},), got {tuple(v.shape)}")
    return v


def stratified(
    near: torch.Tensor, far: torch.Tensor, n: int, generator=None, perturb: bool = True
) -> torch.Tensor:
    """``n`` stratified distances per ray ``(N, n)``; bin centres when ``perturb`` is False."""
    steps = torch.arange(n, device=near.device, dtype=near.dtype)
    if perturb:
        u = torch.rand(near.shape[0], n, generator=generator, device=near.device,
                       dtype=near.dtype)
    else:
        u = torch.full((near.shape[0], n), 0.5, device=near.device, dtype=near.dtype)
    frac = (steps + u) / n
    return near[:, None] + (far - near)[:, None] * frac


def gaussian(
    mean: torch.Tensor, std: torch.Tensor, n: int, generator=None, perturb: bool = True
) -> torch.Tensor:
    """``n`` draws per ray from ``N(mean, std^2)`` ``(N, n)``.

    Without ``perturb`` the draws are replaced by fixed normal quantiles (deterministic render).
    """
    if perturb:
        eps = torch.randn(mean.shape[0], n, generator=generator, device=mean.device,
                          dtype=mean.dtype)
    else:
        p = (torch.arange(n, device=mean.device, dtype=mean.dtype) + 0.5) / n
        eps = math.sqrt(2.0) * torch.erfinv(2 * p - 1)
        eps = eps.expand(mean.shape[0], n)
    return mean[:, None] + std[:, None] * eps


def valid_prior(depth: torch.Tensor | None, std: torch.Tensor | None) -> torch.Tensor | None:
    """``(N,)`` bool: a usable prior (finite positive depth and finite positive std)."""
    if depth is None:
        return None
    ok = torch.isfinite(depth) & (depth > 0)
    if std is not None:
        ok &= torch.isfinite(std) & (std > 0)
    return ok


def sample_along_rays(
    near,
    far,
    n_strat: int = 32,
    n_surface: int = 16,
    prior_depth: torch.Tensor | None = None,
    prior_std: torch.Tensor | None = None,
    generator: torch.Generator | None = None,
    perturb: bool = True,
    rendered_depth: torch.Tensor | None = None,
    rendered_std: torch.Tensor | None = None,
    default_std: float = 0.05,
) -> torch.Tensor:
    """Sorted sample distances ``t`` ``(N, n_strat + n_surface)`` for ``N`` rays.

    Args:
        near, far: ``(N,)`` or scalars (then ``N`` comes from a prior), ``near < far``.
        prior_depth, prior_std: ``(N,)`` depth prior ``(D, S)``; invalid where ``D <= 0``/NaN.
            A missing ``prior_std`` uses ``default_std``.
        rendered_depth, rendered_std: ``(N,)`` fallback prior ``(D_f, S_f)`` rendered from the
            map for rays whose depth prior is invalid.
        generator: makes the draws reproducible.
    """
    ref = next((v for v in (prior_depth, rendered_depth, near, far) if torch.is_tensor(v)
                and v.dim() == 1), None)
    if ref is None:
        raise ShapeError("sample_along_rays needs (N,) near/far or a (N,) prior to know N")
    n = ref.shape[0]
    like = ref if ref.is_floating_point() else ref.float()
    near = _as_rays(near, n, like, "near")
    far = _as_rays(far, n, like, "far")
    if not bool((far > near).all()):
        raise ShapeError("sample_along_rays: far must be > near on every ray")
    t_strat = stratified(near, far, n_strat, generator, perturb)
    if n_surface <= 0:
        return t_strat
    mean = torch.zeros_like(near)
    std = torch.full_like(near, default_std)
    have = torch.zeros_like(near, dtype=torch.bool)
    for d, s in ((rendered_depth, rendered_std), (prior_depth, prior_std)):
        # Later entries win: the sensor / network prior overrides the rendered one.
        if d is None:
            continue
        d = _as_rays(d, n, like, "prior depth")
        s = _as_rays(s, n, like, "prior std") if s is not None else None
        ok = valid_prior(d, s)
        mean = torch.where(ok, d, mean)
        std = torch.where(ok, s if s is not None else torch.full_like(d, default_std), std)
        have |= ok
    t_surf = gaussian(mean, std, n_surface, generator, perturb)
    t_surf = torch.minimum(torch.maximum(t_surf, near[:, None]), far[:, None])
    t = torch.sort(torch.cat([t_strat, t_surf], dim=-1), dim=-1).values
    if not bool(have.all()):
        # No prior at all: spend the whole budget on a finer stratified set.
        t_fill = stratified(near, far, n_strat + n_surface, generator, perturb)
        t = torch.where(have[:, None], t, t_fill)
    return t
