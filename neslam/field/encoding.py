"""Gaussian Fourier feature encoding of 3-D points (Tancik et al. 2020, as in NICE-SLAM)."""

from __future__ import annotations

import math

import torch
from torch import nn


def gaussian_fourier_matrix(n_features: int, scale: float, seed: int) -> torch.Tensor:
    """Random frequencies ``(3, F)`` drawn from N(0, scale^2) with a fixed seed.

    Drawn on the CPU from its own generator so the matrix (hence the meaning of a pretrained
    decoder) does not depend on the device or on the global RNG state.
    """
    g = torch.Generator().manual_seed(int(seed))
    return torch.randn(3, n_features, generator=g) * scale


def fourier_parts(x: torch.Tensor, B: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Points ``(N, 3)`` and frequencies ``(3, F)`` to ``sin``, ``cos`` ``(N, F)`` each (a
    decoder concatenates them with its features in one copy)."""
    proj = (2.0 * math.pi) * (x @ B)
    return torch.sin(proj), torch.cos(proj)


def fourier_encode(x: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """Points ``(N, 3)`` and frequencies ``(3, F)`` to features ``(N, 2F)`` = [sin, cos]."""
    return torch.cat(fourier_parts(x, B), dim=-1)


class GaussianFourierFeatures(nn.Module):
    """Fixed (non-learnable) Gaussian Fourier features; ``out_dim = 2 * n_features``."""

    def __init__(self, n_features: int, scale: float, seed: int = 0):
        super().__init__()
        self.register_buffer("B", gaussian_fourier_matrix(n_features, scale, seed))

    @property
    def out_dim(self) -> int:
        return 2 * self.B.shape[1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return fourier_encode(x, self.B)

    def parts(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:func:`fourier_parts` of ``x`` ``(N, 3)``."""
        return fourier_parts(x, self.B)
