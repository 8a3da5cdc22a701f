"""Volume rendering of the neural field along rays (NeSLAM Sec. III-C, VolSDF density).

Per ray: ``w_k = alpha_k prod_{j<k} (1 - alpha_j)``, ``D = sum w_k t_k``,
``S^2 = sum w_k (D - t_k)^2``, ``C = sum w_k c_k``; coarse weights come from the coarse grid's
SDF, fine weights from ``s = s_mid + s_fine``.
"""

from __future__ import annotations

import torch

from neslam.errors import ShapeError
from neslam.field.density import (
    effective_beta,
    occupancy_to_alpha,
    sdf_to_density,
    termination_weights,
    weights_from_density,
)


def interval_lengths(t: torch.Tensor, ray_norm: torch.Tensor) -> torch.Tensor:
    """Metric length ``(N, K)`` of the interval after each sample.

    ``t`` is depth along un-normalised directions, so a step in ``t`` spans ``|d|`` metres.
    The last sample reuses the previous interval instead of NeRF's "infinite" one: an infinite
    interval would turn the faint free-space density of a truncated SDF into a full hit.
    """
    dt = t[:, 1:] - t[:, :-1]
    dt = torch.cat([dt, dt[:, -1:]], dim=-1) if t.shape[1] > 1 else torch.ones_like(t)
    return dt * ray_norm[:, None]


def sdf_weights(
    sdf: torch.Tensor, t: torch.Tensor, ray_norm: torch.Tensor, beta: torch.Tensor | float
) -> torch.Tensor:
    """Termination weights ``(N, K)`` of SDF samples ``(N, K)`` at distances ``t`` ``(N, K)``."""
    return weights_from_density(sdf_to_density(sdf, beta), interval_lengths(t, ray_norm))


def occupancy_weights(logits: torch.Tensor) -> torch.Tensor:
    """Termination weights ``(N, K)`` of the occupancy variant from logits ``(N, K)``."""
    return termination_weights(occupancy_to_alpha(logits))


def expected_depth(weights: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Rendered depth ``(N,)`` and its variance ``(N,)`` under the weights."""
    depth = (weights * t).sum(-1)
    var = (weights * (depth[:, None] - t) ** 2).sum(-1)
    return depth, var


def render_rays(
    field, origins: torch.Tensor, dirs: torch.Tensor, t: torch.Tensor, stage: str = "color",
    coarse: bool = True,
) -> dict[str, torch.Tensor]:
    """Render ``N`` rays of a :class:`~neslam.field.NeuralField` at sample distances ``t``.

    Args:
        origins, dirs: ``(N, 3)`` world ray origins and directions with camera z = 1 (not
            normalised, so ``t`` is depth).
        t: ``(N, K)`` sorted sample depths (:func:`neslam.render.sample_along_rays`).
        stage: ``"mid"``, ``"fine"`` or ``"color"`` (see ``NeuralField.query``).
        coarse: False skips the coarse level (no ``*_coarse`` outputs) where nothing reads it.

    Returns:
        ``depth``, ``var`` (fine, S^2), ``depth_coarse``, ``var_coarse`` ``(N,)``,
        ``weights``, ``weights_coarse``, ``sdf`` ``(N, K)``, ``acc`` ``(N,)`` (sum of fine
        weights), and ``color`` ``(N, 3)`` only for ``stage == "color"``.
    """
    check_rays(origins, dirs, t)
    q = query_samples(field, origins, dirs, t, stage, coarse)
    return composite(field, q, t, dirs, stage)


def check_rays(origins: torch.Tensor, dirs: torch.Tensor, t: torch.Tensor) -> None:
    if origins.shape != dirs.shape or origins.dim() != 2 or origins.shape[-1] != 3:
        raise ShapeError(f"origins/dirs must both be (N, 3), got {tuple(origins.shape)} and "
                         f"{tuple(dirs.shape)}")
    if t.dim() != 2 or t.shape[0] != origins.shape[0]:
        raise ShapeError(f"t must be (N, K) with N={origins.shape[0]}, got {tuple(t.shape)}")


def query_samples(field, origins: torch.Tensor, dirs: torch.Tensor, t: torch.Tensor,
                  stage: str, coarse: bool = True) -> dict[str, torch.Tensor]:
    """``field.query`` at the ``(N, K)`` samples ``origins + t dirs``; values ``(N * K, ...)``.

    A ``"color"`` query of a field with ``cfg.color_min_weight`` > 0 that trains none of its
    values here (tracking against it, novel views, metrics) defers the colour (``points``
    and the decoder inputs instead): :func:`composite` decodes it only at the samples that
    carry weight, which most of a ray's samples, in free space or behind the surface, do not.
    A render that trains the map decodes every sample: Adam scales each value's step to its
    gradient's size, so even the faint gradients of those samples move what they touch."""
    pts = origins[:, None, :] + t[..., None] * dirs[:, None, :]
    pts = pts.reshape(-1, 3)
    if stage == "color" and _color_min_weight(field) > 0 and not _trains(field):
        q = field.query(pts, stage, coarse, defer_color=True)
        q["points"] = pts
        return q
    return field.query(pts, stage, coarse)


def _color_min_weight(field) -> float:
    cfg = getattr(field, "cfg", None)
    return float(getattr(cfg, "color_min_weight", 0.0)) if hasattr(field, "decode_color") else 0.0


def _trains(field) -> bool:
    """A backward pass from this query would reach one of the field's values."""
    return torch.is_grad_enabled() and any(p.requires_grad for p in field.parameters())


def composite(field, q: dict, t: torch.Tensor, dirs: torch.Tensor, stage: str = "color"
              ) -> dict[str, torch.Tensor]:
    """Composite a :func:`query_samples` result ``q`` along ``(N, K)`` samples ``t``.

    ``q`` may come from a deeper query than ``stage`` (the mapper decodes the fine SDF in its
    mid stage for the SDF supervision): a ``"mid"`` stage then renders ``sdf_mid``, exactly as
    a mid query would; a ``q`` without ``sdf_coarse`` gives no ``*_coarse`` outputs. Returns
    what :func:`render_rays` returns.
    """
    n, k = t.shape
    sdf = (q["sdf_mid"] if stage == "mid" else q["sdf"]).view(n, k)
    if field.cfg.sdf:
        beta = effective_beta(field.beta, field.cfg.beta_min)
        norm = dirs.norm(dim=-1)

        def weights(s):
            return sdf_weights(s, t, norm, beta)
    else:
        def weights(s):  # the sdf* keys of the occupancy variant are negated logits
            return occupancy_weights(-s)
    w = weights(sdf)
    depth, var = expected_depth(w, t)
    out = {"depth": depth, "var": var, "weights": w, "sdf": sdf, "acc": w.sum(-1)}
    if "sdf_coarse" in q:
        w_c = weights(q["sdf_coarse"].view(n, k))
        depth_c, var_c = expected_depth(w_c, t)
        out.update(depth_coarse=depth_c, var_coarse=var_c, weights_coarse=w_c)
    if stage == "color" and "color" in q:
        out["color"] = (w[..., None] * q["color"].view(n, k, 3)).sum(1)
    elif stage == "color" and "z0" in q:
        out["color"] = (w[..., None] * _weighted_colors(field, q, w).view(n, k, 3)).sum(1)
    return out


def _weighted_colors(field, q: dict, w: torch.Tensor) -> torch.Tensor:
    """``(N * K, 3)`` colours of a deferred query ``q``: decoded where the weight ``w``
    ``(N, K)`` exceeds ``field.cfg.color_min_weight``, zero elsewhere (those samples add at
    most that weight each to their pixel, and no gradient)."""
    keep = (w.detach().reshape(-1) > _color_min_weight(field)).nonzero().squeeze(1)
    rgb = field.decode_color(*(q[key][keep] for key in ("points", "z0", "z1", "z2")))
    full = rgb.new_zeros(w.numel(), 3)
    # rows are distinct: a plain (deterministic) scatter, differentiable in rgb
    return full.index_put((keep,), rgb)
