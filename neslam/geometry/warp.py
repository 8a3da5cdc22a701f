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


def splat_depth(
    depth_src: torch.Tensor,
    T_dst_src: torch.Tensor,
    K_src: torch.Tensor,
    K_dst: torch.Tensor | None = None,
    size: tuple[int, int] | None = None,
    return_index: bool = False,
):
    """Forward-warp a depth map into another view: each source point to its nearest
    destination pixel, the nearest point winning (a z-buffer).

    The backward warps above need the destination's depth; this gives an estimate of it
    (e.g. a depth prior for rendering a view near a keyframe). Pixels no point lands on,
    disocclusions and the view's new border, are 0.

    Args:
        depth_src: ``(B, 1, H, W)`` (0 = missing).
        T_dst_src: ``(B, 4, 4)`` or ``(4, 4)`` source-to-destination rigid transform.
        K_src: ``(B, 3, 3)`` or ``(3, 3)``; ``K_dst`` defaults to it.
        size: destination ``(h, w)``; defaults to the source's.

    Returns:
        depth ``(B, 1, h, w)`` of the destination camera (z, not ray length); with
        ``return_index`` also the flat source pixel ``(B, 1, h, w)`` that won each pixel
        (-1 = none), to carry other source channels along (ties: the larger index).
    """
    _check_image(depth_src, "depth_src")
    B, _, H, W = depth_src.shape
    h, w = (H, W) if size is None else size
    K_dst = K_src if K_dst is None else K_dst
    K_dst = K_dst[None].expand(B, 3, 3) if K_dst.dim() == 2 else K_dst
    T = T_dst_src[None].expand(B, 4, 4) if T_dst_src.dim() == 2 else T_dst_src
    pts = backproject_depth(depth_src, K_src).flatten(2).transpose(1, 2)  # (B, HW, 3)
    pts = transform_points(T.to(pts.dtype), pts)
    z = pts[..., 2]
    uv = project(pts, K_dst[:, None].expand(B, H * W, 3, 3).to(pts.dtype)).round()
    ok = (depth_src.flatten(1) > 0) & (z > 1e-6) & _inside(uv, w, h)
    u = uv[..., 0].clamp(0, w - 1).long()
    v = uv[..., 1].clamp(0, h - 1).long()
    flat = torch.where(ok, v * w + u, torch.full_like(u, h * w))  # h * w: a discard slot
    zbuf = torch.full((B, h * w + 1), float("inf"), dtype=z.dtype, device=z.device)
    zbuf = zbuf.scatter_reduce(1, flat, torch.where(ok, z, torch.full_like(z, float("inf"))),
                               reduce="amin")
    out = zbuf[:, : h * w]
    depth = torch.where(torch.isfinite(out), out, torch.zeros_like(out)).reshape(B, 1, h, w)
    if not return_index:
        return depth
    won = ok & (z == zbuf.gather(1, flat))
    src = torch.arange(H * W, device=z.device).expand(B, -1)
    index = torch.full((B, h * w + 1), -1, dtype=torch.long, device=z.device)
    index = index.scatter_reduce(1, torch.where(won, flat, torch.full_like(flat, h * w)),
                                 torch.where(won, src, torch.full_like(src, -1)), reduce="amax")
    return depth, index[:, : h * w].reshape(B, 1, h, w)
