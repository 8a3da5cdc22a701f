"""SDF / occupancy to per-sample opacity.

VolSDF (Yariv et al. 2021): ``sigma = alpha * Psi_beta(-s)`` with ``alpha = 1 / beta`` and
``Psi_beta`` the CDF of a zero-mean Laplace distribution of scale ``beta``. Applied to ``-s`` so
that density tends to ``1 / beta`` inside (s < 0) and to 0 in free space. (The paper's Eq. writes
Psi of ``s`` directly, which would put the density outside the surface.)
"""

from __future__ import annotations

import torch


def laplace_cdf(s: torch.Tensor, beta: torch.Tensor | float) -> torch.Tensor:
    """``Psi_beta(s)``: 0.5 exp(s / beta) for s <= 0, 1 - 0.5 exp(-s / beta) for s > 0."""
    # One expression for both branches keeps autograd free of the unused branch's overflow.
    e = 0.5 * torch.exp(-s.abs() / beta)
    return torch.where(s <= 0, e, 1.0 - e)


def sdf_to_density(sdf: torch.Tensor, beta: torch.Tensor | float) -> torch.Tensor:
    """VolSDF density ``(1 / beta) * Psi_beta(-sdf)`` (same shape as ``sdf``)."""
    return laplace_cdf(-sdf, beta) / beta


def effective_beta(beta_param: torch.Tensor, beta_min: float) -> torch.Tensor:
    """Positive beta from the unconstrained learnable parameter (VolSDF: |b| + beta_min)."""
    return beta_param.abs() + beta_min


def density_to_alpha(sigma: torch.Tensor, deltas: torch.Tensor) -> torch.Tensor:
    """Opacity of each interval ``1 - exp(-sigma * delta)``."""
    return 1.0 - torch.exp(-sigma * deltas)


def occupancy_to_alpha(logits: torch.Tensor) -> torch.Tensor:
    """The "w/o SDF" variant: the decoded occupancy probability is the opacity (NICE-SLAM)."""
    return torch.sigmoid(logits)


def weights_from_density(sigma: torch.Tensor, deltas: torch.Tensor) -> torch.Tensor:
    """Termination weights ``(N, K)`` from densities, with transmittance ``exp(-cumsum)``.

    Equal to :func:`termination_weights` of :func:`density_to_alpha` but without a cumprod,
    whose gradient is unstable when an interval is fully opaque.
    """
    tau = sigma * deltas
    acc = torch.cumsum(tau, dim=-1) - tau  # exclusive prefix sum: optical depth before k
    return torch.exp(-acc) * (1.0 - torch.exp(-tau))


def termination_weights(alpha: torch.Tensor) -> torch.Tensor:
    """``w_k = alpha_k prod_{j<k} (1 - alpha_j)`` along the last axis ``(N, K)``."""
    trans = torch.cumprod(1.0 - alpha + 1e-10, dim=-1)
    trans = torch.cat([torch.ones_like(trans[..., :1]), trans[..., :-1]], dim=-1)
    return alpha * trans
