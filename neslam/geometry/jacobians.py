"""Analytic Jacobians w.r.t. a camera pose's right se(3) increment, for Gauss-Newton steps.

The convention is :class:`~neslam.geometry.PoseParameter`'s: ``T_wc(xi) = T_wc exp(xi)`` with
``xi = [v, w]`` (translation first), differentiated at ``xi = 0``. Tests compare every one
with autograd through :func:`~neslam.geometry.se3_exp`.
"""

from __future__ import annotations

import torch

from neslam.errors import ShapeError
from neslam.geometry.projection import unproject


def skew(v: torch.Tensor) -> torch.Tensor:
    """Cross-product matrices ``(..., 3, 3)`` of vectors ``(..., 3)``: ``skew(a) b = a x b``."""
    if v.shape[-1] != 3:
        raise ShapeError(f"skew expects (..., 3), got {tuple(v.shape)}")
    z = torch.zeros_like(v[..., 0])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return torch.stack([z, -w, y, w, z, -x, -y, x, z], -1).reshape(*v.shape[:-1], 3, 3)


def ray_pose_jacobian(uv: torch.Tensor, K: torch.Tensor, T_wc: torch.Tensor
                      ) -> tuple[torch.Tensor, torch.Tensor]:
    """How the rays of :func:`~neslam.geometry.pixel_rays` move with the pose.

    Args:
        uv: ``(N, 2)`` pixels; K: ``(3, 3)``; T_wc: ``(4, 4)`` camera-to-world.

    Returns:
        ``d origin / d xi`` and ``d direction / d xi``, each ``(N, 3, 6)``. The origin moves
        with ``v`` only (``R``), the direction ``R c`` (``c`` the camera-frame ray, z = 1)
        with ``w`` only (``-R [c]_x``).
    """
    if uv.dim() != 2 or uv.shape[-1] != 2:
        raise ShapeError(f"uv must be (N, 2), got {tuple(uv.shape)}")
    if T_wc.shape != (4, 4):
        raise ShapeError(f"T_wc must be (4, 4), got {tuple(T_wc.shape)}")
    n = uv.shape[0]
    R = T_wc[:3, :3]
    c = unproject(uv, torch.ones_like(uv[:, :1]), K.to(uv))
    d_o = torch.zeros(n, 3, 6, dtype=R.dtype, device=R.device)
    d_o[:, :, :3] = R
    d_d = torch.zeros_like(d_o)
    d_d[:, :, 3:] = -R @ skew(c.to(R))
    return d_o, d_d


def projection_pose_jacobian(points_cam: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """``d uv / d xi`` ``(N, 2, 6)`` of points fixed in the world, seen at camera-frame
    ``points_cam (N, 3)``, when the observing camera moves by ``T_wc exp(xi)``.

    The point in the moved camera is ``exp(-xi) p ~ p - v + [p]_x w``, chained with the
    pinhole derivative ``[[fx/z, 0, -fx x/z^2], [0, fy/z, -fy y/z^2]]`` (skew ignored).
    """
    if points_cam.dim() != 2 or points_cam.shape[-1] != 3:
        raise ShapeError(f"points_cam must be (N, 3), got {tuple(points_cam.shape)}")
    p = points_cam
    x, y, z = p[:, 0], p[:, 1], p[:, 2].clamp_min(1e-6)
    fx, fy = K[0, 0].to(p), K[1, 1].to(p)
    zero = torch.zeros_like(z)
    d_uv_p = torch.stack([fx / z, zero, -fx * x / z ** 2,
                          zero, fy / z, -fy * y / z ** 2], -1).reshape(-1, 2, 3)
    eye = torch.eye(3, dtype=p.dtype, device=p.device).expand(p.shape[0], 3, 3)
    d_p_xi = torch.cat([-eye, skew(p)], -1)
    return d_uv_p @ d_p_xi
