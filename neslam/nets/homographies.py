"""Random homographies and homographic adaptation (SuperPoint Sec. 5).

Homographies map *source* pixels to *destination* pixels, the convention of
:func:`neslam.geometry.warp_homography`; every image warp here goes through it.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import torch

from neslam.geometry import warp_homography


def sample_homography(
    rng: np.random.Generator,
    height: int,
    width: int,
    patch_ratio: float = 0.85,
    perspective: float = 0.1,
    scale: tuple[float, float] = (0.85, 1.15),
    max_angle: float = math.radians(25),
    translation: bool = True,
    max_tries: int = 50,
) -> torch.Tensor:
    """A random homography ``(3, 3)`` float64 that maps the image onto a view of a patch.

    A centred patch (``patch_ratio`` of the image) gets perspective corner jitter, a
    scale and a rotation about its centre and a translation that keeps it inside the
    image; the homography maps that quad onto the full image, so the warped image is
    mostly covered. Amplitudes are fractions of the image size, so they do not depend
    on resolution.
    """
    corners = np.array([[0, 0], [width - 1, 0], [width - 1, height - 1], [0, height - 1]],
                       dtype=np.float64)
    centre = corners.mean(0)
    top = corners.max(0)
    quad = centre + (corners - centre) * patch_ratio  # fallback: plain centred crop
    for _ in range(max_tries):
        q = centre + (corners - centre) * patch_ratio
        jitter = rng.uniform(-perspective, perspective, (4, 2)) * [width, height] * patch_ratio
        s = rng.uniform(*scale)
        a = rng.uniform(-max_angle, max_angle)
        R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        q = centre + ((q + jitter - centre) * s) @ R.T
        lo, hi = q.min(0), q.max(0)
        if (lo < 0).any() or (hi > top).any():
            continue  # the patch must lie in the image so the warp has no empty border
        if translation:
            q = q + rng.uniform(-lo, top - hi)
        quad = q
        break
    H = cv2.getPerspectiveTransform(quad.astype(np.float32), corners.astype(np.float32))
    return torch.from_numpy(H.astype(np.float64))


def warp_points(uv: torch.Tensor, H: torch.Tensor) -> torch.Tensor:
    """Pixels ``(N, 2)`` (or ``(B, N, 2)`` with ``H (B, 3, 3)``) through a homography.

    A 2D-point op the geometry layer does not have yet (kornia ``transform_points``).
    """
    from kornia.geometry.linalg import transform_points

    H = H.to(uv.dtype)
    if uv.dim() == 2:
        return transform_points(H[None], uv[None])[0]
    return transform_points(H, uv)


def inside_image(uv: torch.Tensor, height: int, width: int, margin: float = 0.0) -> torch.Tensor:
    """Mask ``(...,)`` of pixels within ``[margin, size - 1 - margin]``."""
    u, v = uv[..., 0], uv[..., 1]
    return (u >= margin) & (u <= width - 1 - margin) & (v >= margin) & (v <= height - 1 - margin)


@torch.no_grad()
def homographic_adaptation(
    net: torch.nn.Module,
    image: torch.Tensor,
    n_homographies: int = 16,
    rng: np.random.Generator | None = None,
    chunk: int = 8,
    **homography_kw,
) -> torch.Tensor:
    """Detector heatmap averaged over random warps of the image.

    Each copy ``warp(I, H_i)`` is detected, its heatmap unwarped with ``H_i^-1`` and
    averaged where it has support; the identity is always included.

    Args:
        net: a :class:`~neslam.nets.keypoint_net.KeypointNet` (used in eval mode).
        image: ``(1, 1, H, W)`` grey.

    Returns:
        aggregated heatmap ``(1, 1, H, W)``.
    """
    rng = rng or np.random.default_rng(0)
    was_training = net.training
    net.eval()
    _, _, Hh, Ww = image.shape
    Hs = [torch.eye(3, dtype=torch.float64)] + [
        sample_homography(rng, Hh, Ww, **homography_kw) for _ in range(n_homographies)
    ]
    Hs = torch.stack(Hs).to(image.dtype).to(image.device)
    num = torch.zeros_like(image)
    den = torch.zeros_like(image)
    for i in range(0, Hs.shape[0], chunk):
        Hc = Hs[i:i + chunk]
        b = Hc.shape[0]
        warped, m_w = warp_homography(image.expand(b, -1, -1, -1), Hc)
        heat = net(warped)["heatmap"] * m_w
        Hinv = torch.linalg.inv(Hc)
        back, m_b = warp_homography(heat, Hinv)
        support, _ = warp_homography(m_w, Hinv)
        w = (support > 0.999).to(image.dtype) * m_b
        num += (back * w).sum(0, keepdim=True)
        den += w.sum(0, keepdim=True)
    if was_training:
        net.train()
    return num / den.clamp(min=1.0)
