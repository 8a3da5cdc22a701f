"""Whole-image rendering at any pose (novel views), in bounded-memory chunks."""

from __future__ import annotations

import torch

from neslam.errors import ShapeError
from neslam.geometry import Intrinsics, pixel_grid, pixel_rays
from neslam.render.sampler import sample_along_rays, valid_prior
from neslam.render.volume import render_rays


def _rendered_prior(field, o, d, near, far, n_strat, n_surface, passes, stage):
    """``(D_f, S_f)`` ``(N,)`` of rays without a prior; D_f = 0 where the ray escapes.

    Each pass resolves the surface only to about its sample spacing near D_f, so S_f is floored
    by that spacing: a sharp (small beta) surface would otherwise report a tiny S_f around a
    depth that is off by a whole stratified bin.
    """
    k = n_strat + n_surface
    t = sample_along_rays(near, far, k, 0, perturb=False)
    floor = (far - near) / k
    depth = std = None
    for i in range(max(1, passes)):
        if i > 0:
            t = sample_along_rays(near, far, n_strat, n_surface, perturb=False,
                                  rendered_depth=depth, rendered_std=std)
            # Surface samples are ~2.5 std / n_surface apart near the mean.
            floor = std * 2.5 / max(n_surface, 1)
        out = render_rays(field, o, d, t, stage, coarse=False)
        hit = out["acc"] > 0.5
        depth = torch.where(hit, out["depth"] / out["acc"].clamp_min(1e-6), 0.0)
        std = torch.maximum(out["var"].clamp_min(0).sqrt(), floor)
    return depth, std


@torch.no_grad()
def render_image(
    field,
    T_wc: torch.Tensor,
    intrinsics: Intrinsics,
    near: float,
    far: float,
    chunk: int = 4096,
    stage: str = "color",
    prior_depth: torch.Tensor | None = None,
    prior_std: torch.Tensor | None = None,
    n_strat: int = 32,
    n_surface: int = 16,
    prior_passes: int = 3,
) -> dict[str, torch.Tensor]:
    """Colour ``(H, W, 3)``, depth ``(H, W)`` and depth std ``(H, W)`` seen from ``T_wc``.

    With a ``prior_depth`` ``(H, W)`` (0 = missing) the surface samples follow it; pixels
    without one first get a rendered prior ``(D_f, S_f)`` (the paper's fallback): a stratified
    pass, refined by ``prior_passes - 1`` passes that each sample around the previous estimate.
    Sampling is deterministic (bin centres and normal quantiles): a view renders identically.
    """
    device = field.bounds.device
    H, W = intrinsics.height, intrinsics.width
    T = torch.as_tensor(T_wc, dtype=torch.float32, device=device)
    if T.shape != (4, 4) or not torch.isfinite(T).all():
        raise ShapeError(f"T_wc must be a finite (4, 4) pose, got shape {tuple(T.shape)}")
    K = intrinsics.matrix_tensor(device)
    uv = pixel_grid(H, W, device).reshape(-1, 2)
    origins, dirs = (v[0] for v in pixel_rays(uv, K, T))
    pd = ps = None
    if prior_depth is not None:
        pd = torch.as_tensor(prior_depth, dtype=torch.float32, device=device)
        if pd.shape != (H, W):
            raise ShapeError(f"prior_depth must be ({H}, {W}), got {tuple(pd.shape)}")
        pd = pd.reshape(-1)
        ps = None if prior_std is None else torch.as_tensor(
            prior_std, dtype=torch.float32, device=device).reshape(-1)
    keys = ("color", "depth", "std") if stage == "color" else ("depth", "std")
    parts = {k: [] for k in keys}
    for s in range(0, H * W, chunk):
        sl = slice(s, min(s + chunk, H * W))
        o, d = origins[sl], dirs[sl]
        n = o.shape[0]
        nr = torch.full((n,), float(near), device=device)
        fr = torch.full((n,), float(far), device=device)
        p_d = pd[sl] if pd is not None else None
        p_s = ps[sl] if ps is not None else None
        rd = rs = None
        need = (torch.ones(n, dtype=torch.bool, device=device) if p_d is None
                else ~valid_prior(p_d, p_s))
        if bool(need.any()):
            # only the rays without a prior pay for the extra passes (a sensor frame's holes
            # are a few percent of a chunk); the others ignore rd / rs
            rd, rs = torch.zeros(n, device=device), torch.ones(n, device=device)
            rd[need], rs[need] = _rendered_prior(
                field, o[need], d[need], nr[need], fr[need], n_strat, n_surface, prior_passes,
                "mid" if stage == "mid" else "fine")
        t = sample_along_rays(nr, fr, n_strat, n_surface, p_d, p_s, perturb=False,
                              rendered_depth=rd, rendered_std=rs)
        out = render_rays(field, o, d, t, stage, coarse=False)
        out["std"] = out["var"].clamp_min(0).sqrt()
        for k in keys:
            parts[k].append(out[k])
    return {k: torch.cat(v).reshape(H, W, -1).squeeze(-1) for k, v in parts.items()}
