"""Multi-resolution hash encoding of world points (Mueller et al. 2022, as Co-SLAM's colour).

Level ``l`` has a world-anchored lattice of voxel ``v_l`` (geometric from ``coarsest`` to
``finest``); vertex ``(i, j, k)`` reads row ``h(i, j, k) mod T`` of that level's table of ``T``
rows. A point's feature at a level is the trilinear blend of its cell's 8 vertex rows; the
levels are concatenated. The lattice needs no bounds, so the map grows without reallocation,
and memory is ``levels * T * features`` floats whatever the scene size: fine colour detail (a
few cm) at a cost a dense grid of that voxel could not pay on a CPU.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from neslam.errors import ShapeError
from neslam.field import fused
from neslam.field.grids import corner_weights, weighted_row_sum

# the spatial hash primes of Teschner et al. 2003 (Instant-NGP's choice), first one 1
_PRIMES = (1, 2654435761, 805459861)
# the same primes as wrapped int32: products and XORs mod 2^32 keep the low bits that pick a
# row (tables have at most 2^26 rows), and int32 halves the memory traffic of the hashing
_PRIMES32 = tuple(p - 2**32 if p >= 2**31 else p for p in _PRIMES)


def level_voxels(levels: int, coarsest: float, finest: float) -> list[float]:
    """Voxel sizes of the ``levels`` levels, geometric from ``coarsest`` to ``finest``."""
    if levels == 1:
        return [float(finest)]
    r = (finest / coarsest) ** (1.0 / (levels - 1))
    return [float(coarsest * r ** i) for i in range(levels)]


def hash_rows(ijk: torch.Tensor, table_size: int) -> torch.Tensor:
    """Rows ``(...,)`` of integer vertices ``ijk`` ``(..., 3)`` (int64) in a table of
    ``table_size`` (a power of two) rows: XOR of coordinate times prime, modulo the size."""
    h = ijk[..., 0] * _PRIMES[0]
    h = torch.bitwise_xor(h, ijk[..., 1] * _PRIMES[1])
    h = torch.bitwise_xor(h, ijk[..., 2] * _PRIMES[2])
    return torch.bitwise_and(h, table_size - 1)  # = h mod size, also for negative h


class HashGrid(nn.Module):
    """``levels`` hashed lattices of ``features`` channels each; ``forward`` maps world points
    ``(N, 3)`` to ``(N, levels * features)``. All tables are one ``(levels * T, features)``
    parameter ``feat`` (level ``l`` owns rows ``[l T, (l + 1) T)``), read by one gather per
    query."""

    def __init__(self, levels: int = 4, features: int = 4, log2_table: int = 16,
                 coarsest: float = 0.16, finest: float = 0.02, init_std: float = 1e-4,
                 generator: torch.Generator | None = None, kernel: str = "auto"):
        super().__init__()
        self.kernel = kernel  # "auto": float32 CPU lookups in C (neslam.field.fused)
        if levels < 1 or features < 1 or not 4 <= log2_table <= 26:
            raise ValueError("HashGrid needs levels >= 1, features >= 1, 4 <= log2_table <= 26")
        if not (0 < finest <= coarsest and math.isfinite(coarsest)):
            raise ValueError(f"HashGrid voxels must satisfy 0 < finest <= coarsest, got "
                             f"{finest}, {coarsest}")
        self.levels, self.features, self.table_size = levels, features, 2 ** log2_table
        self.voxels = level_voxels(levels, coarsest, finest)
        self.register_buffer("inv_voxel", torch.tensor([1.0 / v for v in self.voxels]))
        noise = torch.randn(levels * self.table_size, features, generator=generator) * init_std
        self.feat = nn.Parameter(noise.float())

    @property
    def out_dim(self) -> int:
        return self.levels * self.features

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Features ``(N, levels * features)`` at world points ``(N, 3)``."""
        if x.dim() != 2 or x.shape[-1] != 3:
            raise ShapeError(f"hash grid query points must be (N, 3), got {tuple(x.shape)}")
        lib = fused.kernels_for(self.kernel, x, self.feat)
        if lib is not None:
            return fused.FusedHash.apply(lib, self.feat, self.inv_voxel, x)
        n, L = x.shape[0], self.levels
        u = x[:, None, :] * self.inv_voxel.to(x)[None, :, None]  # (N, L, 3) lattice coords
        i0 = u.detach().floor()
        f = u - i0
        # per axis the two corner coordinates times the axis' prime, (N, L, 2) each; their
        # XORs over the 8 corners (z, y, x order, as the weights) are the hashes
        two = torch.arange(2, device=x.device, dtype=torch.int32)
        i0 = i0.to(torch.int32)
        hx, hy, hz = ((i0[..., a, None] + two) * _PRIMES32[a] for a in range(3))
        h = torch.bitwise_xor(torch.bitwise_xor(hz[..., :, None, None], hy[..., None, :, None]),
                              hx[..., None, None, :]).reshape(n, L, 8)
        rows = torch.bitwise_and(h, self.table_size - 1)
        rows = rows + (torch.arange(L, device=x.device, dtype=torch.int32)
                       * self.table_size)[None, :, None]
        w = corner_weights(f)  # (N, L, 8)
        out = weighted_row_sum(self.feat, rows.reshape(n * L, 8),
                               w.reshape(n * L, 8).to(self.feat.dtype))
        return out.view(n, L * self.features)

    def reallocate(self, bounds=None, generator=None) -> bool:
        """Nothing to grow: the lattices are unbounded (the FeatureGrid interface)."""
        return False
