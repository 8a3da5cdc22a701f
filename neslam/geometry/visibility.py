"""Depth tests of world points against depth images: seen, and seen through.

A point is *seen* by a view when it projects inside the image, in front of the camera, with a
depth reading there, and lies no more than ``behind_tol`` behind that reading. It *violates
free space* when it lies more than ``front_tol`` in front of the nearest reading of its
``window x window`` pixel neighbourhood: that camera looked through the point and saw a
surface behind it. The neighbourhood minimum keeps points at depth edges, which round onto the
background, from counting.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from neslam.errors import ShapeError
from neslam.geometry.camera import Intrinsics
from neslam.geometry.projection import in_frustum, world_to_pixels


def nearest_depth(depth: torch.Tensor, window: int = 3) -> torch.Tensor:
    """``(H, W)`` smallest valid depth of each ``window x window`` neighbourhood (0 = none)."""
    if depth.dim() != 2:
        raise ShapeError(f"depth must be (H, W), got {tuple(depth.shape)}")
    if window < 1 or window % 2 == 0:
        raise ShapeError(f"window must be a positive odd integer, got {window}")
    big = torch.finfo(depth.dtype).max
    d = torch.where(torch.isfinite(depth) & (depth > 0), depth, torch.full_like(depth, big))
    m = -F.max_pool2d(-d[None, None], window, stride=1, padding=window // 2)[0, 0]
    return torch.where(m < big, m, torch.zeros_like(m))


def _check_views(points, poses, depths, intrinsics: Intrinsics) -> tuple[int, int]:
    """Raise ShapeError unless points are ``(N, 3)``, poses ``(F, 4, 4)`` and depths
    ``(F, H, W)`` of the intrinsics' size; returns ``(H, W)``."""
    if points.dim() != 2 or points.shape[-1] != 3:
        raise ShapeError(f"points must be (N, 3), got {tuple(points.shape)}")
    if poses.dim() != 3 or poses.shape[1:] != (4, 4) or depths.dim() != 3 \
            or depths.shape[0] != poses.shape[0]:
        raise ShapeError(f"poses (F, 4, 4) and depths (F, H, W) must match, got "
                         f"{tuple(poses.shape)} and {tuple(depths.shape)}")
    H, W = intrinsics.height, intrinsics.width
    if tuple(depths.shape[1:]) != (H, W):
        raise ShapeError(f"depths are {tuple(depths.shape[1:])}, intrinsics {(H, W)}")
    return H, W


def _pixels_in_view(points: torch.Tensor, K: torch.Tensor, T: torch.Tensor, W: int, H: int):
    """Points ``(P, 3)`` in view ``T (4, 4)``: inside the image and in front (``(P,)`` bool),
    their depth ``z (P,)`` and nearest pixel ``u, v (P,)`` (clamped to the image)."""
    uv, z = world_to_pixels(points[None], K, T[None])
    uv, z = uv[0], z[0]
    u = uv[:, 0].round().long().clamp(0, W - 1)
    v = uv[:, 1].round().long().clamp(0, H - 1)
    return in_frustum(uv, z, W, H), z, u, v


@torch.no_grad()
def depth_visibility(points: torch.Tensor, poses: torch.Tensor, depths: torch.Tensor,
                     intrinsics: Intrinsics, behind_tol: float = 0.1, front_tol: float = 0.05,
                     window: int = 3, chunk: int = 200_000) -> tuple[torch.Tensor, torch.Tensor]:
    """``(seen, violates)`` ``(N,)`` bool over all views (see the module docstring).

    Args:
        points: ``(N, 3)`` world points.
        poses: ``(F, 4, 4)`` camera-to-world poses.
        depths: ``(F, H, W)`` depth in metres (0 = no reading), of ``intrinsics``' size.
    """
    H, W = _check_views(points, poses, depths, intrinsics)
    K = intrinsics.matrix_tensor(points.device, points.dtype)
    seen = torch.zeros(points.shape[0], dtype=torch.bool, device=points.device)
    bad = torch.zeros_like(seen)
    for T, d in zip(poses.to(points), depths.to(points)):
        ref = nearest_depth(d, window)
        for s in range(0, points.shape[0], chunk):
            ok, z, u, v = _pixels_in_view(points[s:s + chunk], K, T, W, H)
            dp, r = d[v, u], ref[v, u]
            seen[s:s + chunk] |= ok & (dp > 0) & (z <= dp + behind_tol)
            bad[s:s + chunk] |= ok & (r > 0) & (z < r - front_tol)
    return seen, bad


@torch.no_grad()
def depth_agreement(points: torch.Tensor, poses: torch.Tensor, depths: torch.Tensor,
                    intrinsics: Intrinsics, tol: float = 0.05,
                    chunk: int = 200_000) -> torch.Tensor:
    """How many views put each point in front of, at, or behind their depth reading.

    A view counts when the point projects inside its image, in front of the camera, onto a
    pixel with a reading ``d``; the point's depth ``z`` there is *free* (``z < d - tol``: the
    camera looked through it), *surface* (``|z - d| <= tol``) or *behind* (``z > d + tol``).
    A point free in one view and on the surface in another marks views that disagree.

    Args:
        points: ``(N, 3)`` world points.
        poses: ``(F, 4, 4)`` camera-to-world poses.
        depths: ``(F, H, W)`` depth in metres (0 = no reading), of ``intrinsics``' size.

    Returns:
        ``(N, 3)`` int64 counts of views: free, surface, behind.
    """
    H, W = _check_views(points, poses, depths, intrinsics)
    K = intrinsics.matrix_tensor(points.device, points.dtype)
    counts = torch.zeros(points.shape[0], 3, dtype=torch.long, device=points.device)
    for T, d in zip(poses.to(points), depths.to(points)):
        for s in range(0, points.shape[0], chunk):
            ok, z, u, v = _pixels_in_view(points[s:s + chunk], K, T, W, H)
            dp = d[v, u]
            ok = ok & torch.isfinite(dp) & (dp > 0)
            r = z - dp
            counts[s:s + chunk, 0] += (ok & (r < -tol)).long()
            counts[s:s + chunk, 1] += (ok & (r.abs() <= tol)).long()
            counts[s:s + chunk, 2] += (ok & (r > tol)).long()
    return counts
