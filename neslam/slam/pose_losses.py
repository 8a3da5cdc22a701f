"""The losses a pose is fitted by, shared by tracking, the keypoint front end and the bundle
adjustment of mapping: NICE-SLAM's depth + colour pose loss with its outlier rejection, pixel
gathering, and the 3x3 patches and ICP inputs of keypoint tracking (Sec. III-E)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from neslam.render.losses import color_l1, uncertainty_depth_loss


def patch_offsets(size: int, device=None) -> torch.Tensor:
    """Pixel offsets ``(size * size, 2)`` of a square patch centred on 0, centre first."""
    r = size // 2
    dv, du = torch.meshgrid(torch.arange(-r, r + 1.0, device=device),
                            torch.arange(-r, r + 1.0, device=device), indexing="ij")
    off = torch.stack([du, dv], -1).reshape(-1, 2)
    centre = off.abs().sum(-1) == 0
    return torch.cat([off[centre], off[~centre]])


def expand_patches(uv: torch.Tensor, size: int, width: int, height: int) -> torch.Tensor:
    """Pixels ``(N * size^2, 2)`` of the ``size x size`` patch around each of ``uv (N, 2)``,
    clamped to the image (patches are contiguous per keypoint)."""
    off = patch_offsets(size, uv.device).to(uv.dtype)
    px = uv.round()[:, None, :] + off[None]
    px[..., 0] = px[..., 0].clamp(0, width - 1)
    px[..., 1] = px[..., 1].clamp(0, height - 1)
    return px.reshape(-1, 2)


@dataclass
class KeypointTerm:
    """What the ICP term needs: the previous frame's keypoints ``uv (N, 2)`` with their depth
    ``(N,)``, descriptors ``(N, D)`` and camera-to-world pose ``(4, 4)``, and this frame's
    detections ``cur_uv (M, 2)`` / ``cur_desc (M, D)``."""

    prev_uv: torch.Tensor
    prev_depth: torch.Tensor
    prev_desc: torch.Tensor
    prev_pose: torch.Tensor
    cur_uv: torch.Tensor
    cur_desc: torch.Tensor


def gather(img: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Values of ``(H, W, ...)`` at the nearest pixels of ``uv (N, 2)``."""
    H, W = img.shape[:2]
    u = uv[:, 0].round().long().clamp(0, W - 1)
    v = uv[:, 1].round().long().clamp(0, H - 1)
    return img[v, u]


def depth_inliers(out: dict, D: torch.Tensor, min_valid: int) -> torch.Tensor | None:
    """Rays ``(N,)`` with valid depth ``D`` and no gross residual against the rendered
    ``out["depth"]``, or None when fewer than ``min_valid`` have depth."""
    valid = D > 0
    if int(valid.sum()) < min_valid:
        return None
    # NICE-SLAM's outlier rejection: residuals far above the median are occlusions or
    # unmapped surface, not pose error.
    res = (out["depth"].detach() - D).abs()
    return valid & (res < 10 * res[valid].median() + 1e-6)


def pose_loss(out: dict, D: torch.Tensor, C: torch.Tensor, color_weight: float,
              min_valid: int) -> tuple[torch.Tensor, torch.Tensor | None]:
    """NICE-SLAM's pose loss ``L_D_v + lambda_1 L_c`` of rendered rays ``out`` against depth
    ``D (N,)`` and colour ``C (N, 3)``, and the depth inliers it used (None: colour only)."""
    # without the colour term the render needs no colour (a cheaper "fine" query)
    loss = color_weight * color_l1(out["color"], C) if color_weight > 0 else D.new_zeros(())
    keep = depth_inliers(out, D, min_valid)
    if keep is not None:
        loss = loss + uncertainty_depth_loss(
            D[keep], out["depth_coarse"][keep], out["var_coarse"][keep],
            out["depth"][keep], out["var"][keep],
        )
    return loss, keep
