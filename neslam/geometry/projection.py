"""Projection, back-projection and frustum tests (batched, differentiable).

All camera-frame math is OpenCV-convention (z forward); see :mod:`neslam.geometry.pose`.
"""

from __future__ import annotations

import torch
from kornia.geometry.camera import project_points as _kn_project
from kornia.geometry.camera import unproject_points as _kn_unproject
from kornia.geometry.linalg import transform_points as _kn_transform

from neslam.errors import ShapeError
from neslam.geometry.camera import pixel_grid
from neslam.geometry.pose import pose_inverse


def transform_points(T: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Apply ``(B, 4, 4)`` to points ``(B, N, 3)``."""
    if T.dim() == 2:
        T = T[None]
    squeeze = points.dim() == 2
    if squeeze:
        points = points[None]
    out = _kn_transform(T, points)
    return out[0] if squeeze else out


def project(points_cam: torch.Tensor, K: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """Camera-frame points ``(..., 3)`` to pixels ``(..., 2)`` with ``(..., 3, 3)`` K.

    Points with z near zero are clamped to ``eps`` so gradients stay finite; mask them with
    :func:`in_frustum`.
    """
    z = points_cam[..., 2:3]
    z_safe = torch.where(z.abs() < eps, torch.full_like(z, eps), z)
    p = torch.cat([points_cam[..., :2], z_safe], dim=-1)
    K = K.expand(*p.shape[:-1], 3, 3) if K.dim() == 2 else K
    return _kn_project(p, K)


def unproject(uv: torch.Tensor, depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Pixels ``(..., 2)`` and depths ``(..., 1)`` (z, not ray length) to points ``(..., 3)``."""
    K = K.expand(*uv.shape[:-1], 3, 3) if K.dim() == 2 else K
    return _kn_unproject(uv, depth, K, normalize=False)


def backproject_depth(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Depth ``(B, 1, H, W)`` with K ``(B, 3, 3)`` to camera points ``(B, 3, H, W)``."""
    if depth.dim() != 4 or depth.shape[1] != 1:
        raise ShapeError(f"depth must be (B, 1, H, W), got {tuple(depth.shape)}")
    B, _, H, W = depth.shape
    if K.dim() == 2:
        K = K[None].expand(B, 3, 3)
    uv = pixel_grid(H, W, depth.device, depth.dtype).reshape(1, H * W, 2).expand(B, -1, -1)
    d = depth.reshape(B, H * W, 1)
    pts = unproject(uv, d, K[:, None].expand(B, H * W, 3, 3))
    return pts.reshape(B, H, W, 3).permute(0, 3, 1, 2)


def depth_to_world_points(depth: torch.Tensor, K: torch.Tensor, T_wc: torch.Tensor) -> torch.Tensor:
    """Depth ``(B, 1, H, W)`` to world points ``(B, H*W, 3)`` (row-major pixel order)."""
    pts = backproject_depth(depth, K).flatten(2).transpose(1, 2)
    return transform_points(T_wc, pts)


def world_to_pixels(
    points_w: torch.Tensor, K: torch.Tensor, T_wc: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """World points ``(B, N, 3)`` to pixels ``(B, N, 2)`` and camera depth ``(B, N)``."""
    pc = transform_points(pose_inverse(T_wc), points_w)
    Kb = K if K.dim() == 3 else K[None].expand(pc.shape[0], 3, 3)
    uv = project(pc, Kb[:, None].expand(pc.shape[0], pc.shape[1], 3, 3))
    return uv, pc[..., 2]


def in_frustum(
    uv: torch.Tensor,
    z: torch.Tensor,
    width: int,
    height: int,
    near: float = 1e-3,
    far: float = float("inf"),
    border: float = 0.0,
) -> torch.Tensor:
    """Mask ``(...,)``: projection inside the image (minus ``border`` px), ``near < z < far``."""
    u, v = uv[..., 0], uv[..., 1]
    return (
        (z > near)
        & (z < far)
        & (u >= -0.5 + border)
        & (u <= width - 0.5 - border)
        & (v >= -0.5 + border)
        & (v <= height - 0.5 - border)
    )


def pixel_rays(
    uv: torch.Tensor, K: torch.Tensor, T_wc: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """World rays through pixels ``(B, N, 2)``: origins and directions ``(B, N, 3)``.

    Directions are **not** normalised: they have camera z = 1, so the ray parameter t at
    a point is that point's depth, which is what depth rendering compares against.
    """
    if uv.dim() == 2:
        uv = uv[None]
    if T_wc.dim() == 2:
        T_wc = T_wc[None]
    B, N, _ = uv.shape
    Kb = K if K.dim() == 3 else K[None].expand(B, 3, 3)
    d_cam = unproject(uv, torch.ones_like(uv[..., :1]), Kb[:, None].expand(B, N, 3, 3))
    R = T_wc[:, :3, :3]
    dirs = d_cam @ R.transpose(1, 2)
    origins = T_wc[:, None, :3, 3].expand(B, N, 3)
    return origins, dirs
