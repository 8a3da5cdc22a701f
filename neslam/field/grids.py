"""Dense feature grids with trilinear lookup, anchored to a world lattice.

A grid of voxel size ``v`` stores features at world points ``(i0 + i) * v``: its vertices lie
on the global lattice ``v * Z^3``, so growing the scene bounds only shifts integer indices and
existing features are copied exactly instead of being resampled.
"""

from __future__ import annotations

import contextlib
import math
import threading

import torch
import torch.nn.functional as F
from torch import nn

from neslam.errors import ShapeError
from neslam.field import fused


def lattice_range(bounds: torch.Tensor, voxel: float) -> tuple[list[int], list[int]]:
    """Integer vertex range ``(i0, dims)`` (x, y, z) of the smallest lattice box covering bounds.

    Every axis gets at least 2 vertices so the normalised coordinates stay defined.
    """
    lo = bounds[0].detach().cpu().double().tolist()
    hi = bounds[1].detach().cpu().double().tolist()
    # The small tolerance keeps a bound lying exactly on a vertex from adding an extra layer.
    i0 = [math.floor(a / voxel + 1e-6) for a in lo]
    i1 = [math.ceil(b / voxel - 1e-6) for b in hi]
    dims = [max(b - a + 1, 2) for a, b in zip(i0, i1)]
    return i0, dims


# Corner offsets (x, y, z) of a lattice cell, in the order the weights below are built.
_CORNERS = [(x, y, z) for z in (0, 1) for y in (0, 1) for x in (0, 1)]
_STATE = threading.local()  # per thread: tracking and mapping threads run side by side


@contextlib.contextmanager
def twice_differentiable():
    """Make :func:`trilinear` lookups inside differentiable twice (the Eikonal term
    differentiates the SDF's spatial gradient again). Outside, a fused kernel is used whose
    derivative w.r.t. the query points cannot itself be differentiated."""
    prev = getattr(_STATE, "second_order", False)
    _STATE.second_order = True
    try:
        yield
    finally:
        _STATE.second_order = prev


def second_order() -> bool:
    """True inside :func:`twice_differentiable` (in this thread)."""
    return getattr(_STATE, "second_order", False)


def corner_weights(f: torch.Tensor) -> torch.Tensor:
    """Trilinear weights ``(..., 8)`` of a cell's corners, in ``_CORNERS`` order (x fastest),
    from the fractional position ``f`` ``(..., 3)`` (x, y, z) of points in their cells."""
    fx, fy, fz = f.unbind(-1)
    wx = torch.stack([1 - fx, fx], -1)
    wy = torch.stack([1 - fy, fy], -1)
    wz = torch.stack([1 - fz, fz], -1)
    w = wz[..., :, None, None] * wy[..., None, :, None] * wx[..., None, None, :]
    return w.reshape(*f.shape[:-1], 8)


def trilinear(volume: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """Sample ``(1, C, Dz, Dy, Dx)`` at vertex coordinates ``u`` ``(N, 3)`` (x, y, z) -> ``(N, C)``.

    ``u = 0`` is the first vertex and ``u = D - 1`` the last; outside that range the border
    value is returned (callers mask such points).

    The same values and derivatives as ``F.grid_sample(..., align_corners=True,
    padding_mode="border")``. This layout is copied to channel-last on every call;
    :class:`FeatureGrid` stores its features channel-last and calls :func:`trilinear_table`.
    """
    if volume.dim() != 5 or volume.shape[0] != 1:
        raise ShapeError(f"volume must be (1, C, Dz, Dy, Dx), got {tuple(volume.shape)}")
    C = volume.shape[1]
    dz, dy, dx = volume.shape[-3:]
    return trilinear_table(volume.reshape(C, -1).t().contiguous(), (dx, dy, dz), u)


def trilinear_table(table: torch.Tensor, dims: tuple[int, int, int],
                    u: torch.Tensor, kernel: str = "auto") -> torch.Tensor:
    """Trilinear lookup in a channel-last grid: ``table`` ``(Dz * Dy * Dx, C)`` (row of vertex
    ``(x, y, z)`` = ``(z * Dy + y) * Dx + x``), ``dims = (Dx, Dy, Dz)``, vertex coordinates
    ``u`` ``(N, 3)`` -> ``(N, C)``; border values outside, as :func:`trilinear`.

    Written as a weighted sum of the 8 cell corners: on the CPU the backward of
    ``grid_sample`` scatters point by point and took ~60 % of a mapping step. The sum is
    ``F.embedding_bag`` with per-corner weights (:class:`_CellCornerSum`); under
    :func:`twice_differentiable` it is an explicit gather and product instead, slower but
    differentiable to any order. ``kernel="auto"`` runs float32 CPU lookups outside that block
    in the fused C kernel (:class:`neslam.field.fused.FusedTrilinear`); ``"torch"`` never.
    """
    if u.dim() != 2 or u.shape[-1] != 3:
        raise ShapeError(f"trilinear query must be (N, 3), got {tuple(u.shape)}")
    dx, dy, dz = dims
    if table.dim() != 2 or table.shape[0] != dx * dy * dz:
        raise ShapeError(f"table must be ({dx * dy * dz}, C) for dims {dims}, got "
                         f"{tuple(table.shape)}")
    C = table.shape[1]
    lib = fused.kernels_for(kernel, table, u)
    if lib is not None:
        return fused.FusedTrilinear.apply(lib, table, (dx, dy, dz), u)
    hi = u.new_tensor([dx - 1, dy - 1, dz - 1])
    u = torch.minimum(torch.maximum(u, torch.zeros_like(hi)), hi)
    # the cell's first corner; clamped so a point on the last vertex uses the last cell
    i0 = torch.minimum(u.detach().floor(), hi - 1)
    f = u - i0
    i0 = i0.long()
    base = (i0[:, 2] * dy + i0[:, 1]) * dx + i0[:, 0]
    offs = [(z * dy + y) * dx + x for x, y, z in _CORNERS]
    idx = base[:, None] + torch.tensor(offs, device=u.device)  # (N, 8)
    w = corner_weights(f).to(table.dtype)
    if second_order():
        vals = table.index_select(0, idx.reshape(-1)).view(-1, 8, C)
        # a product and sum: a batched (1 x 8) @ (8 x C) matmul is ~5x slower here
        return (vals * w[..., None]).sum(1)
    return _CellCornerSum.apply(table, idx, tuple(offs), w)


class _CellCornerSum(torch.autograd.Function):
    """``out[n] = sum_c w[n, c] table[idx[n, c]]`` for the 8 corners ``idx[n, c] = idx[n, 0] +
    offs[c]`` of each point's cell (``offs[0] = 0``: the first corner).

    Forward: ``F.embedding_bag``. Backward of the table: one unsorted ``index_add_`` of ``N``
    rows per corner into the table shifted by that corner's offset; embedding_bag's own
    backward sorts all ``8 N`` indices first and was ~2x slower. First order only.
    """

    @staticmethod
    def forward(ctx, table, idx, offs, w):
        ctx.save_for_backward(table, idx, w)
        ctx.offs = offs
        return F.embedding_bag(idx, table, per_sample_weights=w, mode="sum")

    @staticmethod
    def backward(ctx, grad):
        table, idx, w = ctx.saved_tensors
        R = table.shape[0]
        g_table = g_w = None
        if ctx.needs_input_grad[0]:
            g_table = torch.zeros_like(table)
            base = idx[:, 0].contiguous()
            for c, off in enumerate(ctx.offs):  # base + off < R: the cell lies in the grid
                g_table.narrow(0, off, R - off).index_add_(0, base, grad * w[:, c:c + 1])
        if ctx.needs_input_grad[3]:
            # embedding_bag's own fused kernel for the weights (no sort in it)
            n, k = w.shape
            bags = torch.arange(n, device=idx.device)
            g_w = torch.ops.aten._embedding_bag_per_sample_weights_backward(
                grad.contiguous(), table, idx.reshape(-1), bags * k, bags.repeat_interleave(k),
                0, -1)
            g_w = g_w.view(n, k)
        return g_table, None, None, g_w


class _WeightedRowSum(torch.autograd.Function):
    """``out[m] = sum_c w[m, c] table[rows[m, c]]`` with a scatter-add backward.

    The forward is ``F.embedding_bag``'s fused gather-and-sum (10x a gather then a sum), but
    its CPU backward sorts all ``M * K`` indices first, which for the 8 (dense grid) or
    ``levels * 8`` (hash encoding) rows per point cost ~7x its forward; ``index_add_``
    scatters them unsorted. First order only.
    """

    @staticmethod
    def forward(ctx, table, rows, w):
        ctx.save_for_backward(table, rows, w)
        return F.embedding_bag(rows, table, per_sample_weights=w, mode="sum")

    @staticmethod
    def backward(ctx, grad):
        table, rows, w = ctx.saved_tensors
        rows = rows.long()  # index_add_ scatters int64 indices ~2x faster than int32
        g_table = g_w = None
        if ctx.needs_input_grad[0]:
            src = (w[..., None] * grad[:, None, :]).reshape(-1, table.shape[1])
            g_table = torch.zeros_like(table).index_add_(0, rows.reshape(-1), src)
        if ctx.needs_input_grad[2]:
            vals = table.index_select(0, rows.reshape(-1)).view(*rows.shape, table.shape[1])
            g_w = torch.bmm(vals, grad[:, :, None])[..., 0]
        return g_table, None, g_w


def weighted_row_sum(table: torch.Tensor, rows: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """``(M, C)`` weighted sums ``sum_c w[m, c] table[rows[m, c]]`` of rows ``(M, K)`` (int32 or
    int64) of ``table`` ``(R, C)`` with weights ``w`` ``(M, K)``; differentiable once in
    ``table`` and ``w``."""
    return _WeightedRowSum.apply(table, rows, w)


class FeatureGrid(nn.Module):
    """A ``(Dz, Dy, Dx, C)`` parameter volume (channel-last, so a lookup reads it in place)
    with voxel size ``voxel`` (metres)."""

    def __init__(
        self,
        voxel: float,
        channels: int,
        bounds: torch.Tensor,
        init_std: float = 0.01,
        generator: torch.Generator | None = None,
        kernel: str = "auto",
    ):
        super().__init__()
        self.kernel = kernel  # see trilinear_table
        self.voxel = float(voxel)
        self.channels = int(channels)
        self.init_std = float(init_std)
        i0, dims = lattice_range(bounds, self.voxel)
        self.register_buffer("index0", torch.tensor(i0, dtype=torch.int64), persistent=True)
        # feature of never-observed space: new vertices start at fill + noise
        self.register_buffer("fill", torch.zeros(self.channels), persistent=True)
        self.feat = nn.Parameter(self._random(dims[::-1], generator))

    def _random(self, zyx, generator) -> torch.Tensor:
        """``(Dz, Dy, Dx, C)`` fill + noise, drawn on the CPU so the initial map is identical
        on every device for one seed (in channel-first order, as it always was)."""
        noise = (torch.randn((self.channels, *zyx), generator=generator) * self.init_std)
        noise = noise.float().permute(1, 2, 3, 0).contiguous()
        return noise + self.fill.detach().cpu().float()

    @torch.no_grad()
    def set_fill(self, fill: torch.Tensor) -> None:
        """Make ``fill (C,)`` the feature of unobserved space, here and in future growth."""
        delta = fill.to(self.fill) - self.fill
        self.fill.copy_(fill.to(self.fill))
        self.feat.add_(delta.to(self.feat))

    @property
    def dims(self) -> tuple[int, int, int]:
        """Vertex counts ``(Dx, Dy, Dz)``."""
        dz, dy, dx = self.feat.shape[:3]
        return dx, dy, dz

    @property
    def origin(self) -> torch.Tensor:
        """World position ``(3,)`` of vertex (0, 0, 0)."""
        return self.index0.to(self.feat.dtype) * self.voxel

    @property
    def extent_max(self) -> torch.Tensor:
        return self.origin + (torch.tensor(self.dims, device=self.feat.device) - 1) * self.voxel

    def vertex_coords(self, x: torch.Tensor) -> torch.Tensor:
        """World points ``(N, 3)`` to fractional vertex coordinates ``(N, 3)``."""
        return (x - self.origin) / self.voxel

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Features ``(N, C)`` at world points ``(N, 3)``."""
        if x.dim() != 2 or x.shape[-1] != 3:
            raise ShapeError(f"grid query points must be (N, 3), got {tuple(x.shape)}")
        return trilinear_table(self.feat.view(-1, self.channels), self.dims,
                               self.vertex_coords(x), self.kernel)

    @torch.no_grad()
    def reallocate(self, bounds: torch.Tensor, generator: torch.Generator | None = None) -> bool:
        """Grow to cover ``bounds`` ``(2, 3)``; existing vertices keep their features.

        Returns True when a new parameter was allocated (optimisers must then be rebuilt).
        """
        old_i0 = self.index0.tolist()
        old_dims = list(self.dims)
        new_i0, new_dims = lattice_range(bounds, self.voxel)
        # Never shrink: the union of old and new ranges.
        lo = [min(a, b) for a, b in zip(old_i0, new_i0)]
        hi = [max(a + n, b + m) for a, n, b, m in zip(old_i0, old_dims, new_i0, new_dims)]
        dims = [h - l for h, l in zip(hi, lo)]
        if lo == old_i0 and dims == old_dims:
            return False
        new = self._random(dims[::-1], generator).to(self.feat.device)
        ox, oy, oz = (a - b for a, b in zip(old_i0, lo))
        dx, dy, dz = old_dims
        new[oz:oz + dz, oy:oy + dy, ox:ox + dx] = self.feat.data
        self.feat = nn.Parameter(new.to(self.feat.dtype), requires_grad=self.feat.requires_grad)
        self.index0 = torch.tensor(lo, dtype=torch.int64, device=self.index0.device)
        return True
