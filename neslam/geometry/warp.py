"""Image warping by depth and pose, homography warping, and geometric consistency.

These are the ops the keypoint refiner (virtual views -> keyframe) and the ICP loss share.
"""

from __future__ import annotations

import torch
from kornia.geometry.transform import remap, warp_perspective

from neslam.errors import ShapeError
from neslam.geometry.projection import backproject_depth, project, transform_points


def _check_image(x: torch.Tensor, name: str) -> None:
    if x.dim() != 4:
        raise ShapeError(f"{name} must be (B, C, H, W), got {tuple(x.shape)}")


def _inside(uv: torch.Tensor, W: int, H: int, eps: float = 1e-4) -> torch.Tensor:
    # Bilinear sampling needs the point within the outer pixel centres; eps absorbs the
    # round-off of a point that reprojects exactly onto a border pixel.
    u, v = uv[..., 0], uv[..., 1]
    return (u >= -eps) & (u <= W - 1 + eps) & (v >= -eps) & (v <= H - 1 + eps)


def reproject_depth(
    depth_dst: torch.Tensor,
    T_src_dst: torch.Tensor,
    K: torch.Tensor,
    K_src: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Where each destination pixel lands in the source view.

    Args:
        depth_dst: ``(B, 1, H, W)`` depth of the destination view (0 = missing).
        T_src_dst: ``(B, 4, 4)`` maps destination-camera points into the source camera.
        K: ``(B, 3, 3)`` destination camera matrix; ``K_src`` defaults to it.

    Returns:
        uv_src ``(B, H, W, 2)`` source pixel coordinates and z_src ``(B, H, W)`` depth there.
    """
    _check_image(depth_dst, "depth_dst")
    B, _, H, W = depth_dst.shape
    if K.dim() == 2:
        K = K[None].expand(B, 3, 3)
    K_src = K if K_src is None else (K_src[None].expand(B, 3, 3) if K_src.dim() == 2 else K_src)
    pts = backproject_depth(depth_dst, K).flatten(2).transpose(1, 2)  # (B, HW, 3)
    pts_src = transform_points(T_src_dst, pts)
    uv = project(pts_src, K_src[:, None].expand(B, H * W, 3, 3))
    return uv.reshape(B, H, W, 2), pts_src[..., 2].reshape(B, H, W)


def warp_frame_depth(
    image_src: torch.Tensor,
    depth_dst: torch.Tensor,
    T_src_dst: torch.Tensor,
    K: torch.Tensor,
    mode: str = "bilinear",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Render the source image into the destination view through destination depth.

    Args:
        image_src: ``(B, C, H, W)``.
        depth_dst: ``(B, 1, H, W)`` (0 = missing).
        T_src_dst: ``(B, 4, 4)`` destination-to-source rigid transform.
        K: ``(B, 3, 3)`` or ``(3, 3)``, shared by both views.

    Returns:
        warped ``(B, C, H, W)`` and a validity mask ``(B, 1, H, W)`` (depth present, point in
        front of the source camera, inside the source image).
    """
    _check_image(image_src, "image_src")
    _, _, H, W = image_src.shape
    uv, z = reproject_depth(depth_dst, T_src_dst, K)
    warped = remap(
        image_src, uv[..., 0], uv[..., 1], mode=mode, padding_mode="zeros", align_corners=True
    )
    valid = (depth_dst[:, 0] > 0) & (z > 1e-6) & _inside(uv, W, H)
    return warped, valid[:, None].to(image_src.dtype)


def warp_homography(
    image: torch.Tensor, H_mat: torch.Tensor, dsize: tuple[int, int] | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Warp ``(B, C, H, W)`` by homographies ``(B, 3, 3)`` (source pixels -> destination pixels).

    Returns the warped image and the mask ``(B, 1, h, w)`` of pixels that came from inside.
    """
    _check_image(image, "image")
    B, _, H, W = image.shape
    if H_mat.dim() == 2:
        H_mat = H_mat[None].expand(B, 3, 3)
    dsize = (H, W) if dsize is None else dsize
    warped = warp_perspective(image, H_mat, dsize, align_corners=True)
    ones = torch.ones(B, 1, H, W, dtype=image.dtype, device=image.device)
    mask = warp_perspective(ones, H_mat, dsize, align_corners=True, mode="nearest")
    return warped, mask


def depth_consistency(
    depth_a: torch.Tensor,
    depth_b: torch.Tensor,
    T_b_a: torch.Tensor,
    K: torch.Tensor,
    abs_thresh: float = 0.02,
    rel_thresh: float = 0.01,
) -> torch.Tensor:
    """Mask ``(B, 1, H, W)`` of view-a pixels whose 3D point agrees with view b's depth.

    Each valid pixel of a is back-projected, moved into b by ``T_b_a`` and projected; its
    depth in b must match b's depth sampled there within ``max(abs, rel * z)`` metres.
    This is the check that drops unreliable pixels of rendered (virtual) views.
    """
    _check_image(depth_a, "depth_a")
    _check_image(depth_b, "depth_b")
    _, _, H, W = depth_b.shape
    uv, z = reproject_depth(depth_a, T_b_a, K)
    d_b = remap(depth_b, uv[..., 0], uv[..., 1], mode="nearest", align_corners=True)[:, 0]
    inside = _inside(uv, W, H)
    tol = torch.clamp(rel_thresh * z, min=abs_thresh)
    ok = inside & (depth_a[:, 0] > 0) & (d_b > 0) & (z > 0) & ((z - d_b).abs() < tol)
    return ok[:, None]
