"""Keyframes and the NICE-SLAM overlap selection of the active mapping window."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from neslam.geometry import Intrinsics, in_frustum, transform_points, unproject, world_to_pixels


@dataclass
class Keyframe:
    """What mapping needs of a frame, as tensors on the mapping device.

    Attributes:
        index: frame index in the dataset.
        color: ``(H, W, 3)``; depth / std: ``(H, W)`` depth prior D and its S (0 = none).
        pose: ``(4, 4)`` camera-to-world, updated in place if tracking refines it.
    """

    index: int
    timestamp: float
    color: torch.Tensor
    depth: torch.Tensor
    std: torch.Tensor
    pose: torch.Tensor
    intrinsics: Intrinsics
    image_mask: torch.Tensor | None = None  # (H, W) bool, False outside the undistorted image

    def __post_init__(self) -> None:
        # flat indices of pixels with a depth prior: mapping samples P_t of these
        self.valid_idx = torch.nonzero(self.depth.reshape(-1) > 0, as_tuple=False)[:, 0]

    @property
    def n_valid(self) -> int:
        return int(self.valid_idx.numel())

    def holes(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Flat indices ``(M,)`` of the pixels without a depth prior that hold image content,
        and the depth ``(M,)`` of the nearest pixel with one (computed once, on first use)."""
        cached = getattr(self, "_holes", None)
        if cached is None:
            cached = self._holes = hole_fill(self.depth, self.color, self.image_mask)
        return cached


def hole_fill(depth: torch.Tensor, color: torch.Tensor, image_mask: torch.Tensor | None = None
              ) -> tuple[torch.Tensor, torch.Tensor]:
    """Pixels of ``depth (H, W)`` without depth (0) that hold image (``image_mask (H, W)``;
    without one, those whose ``color (H, W, 3)`` is not exactly black), as flat indices
    ``(M,)``, and the depth of the nearest pixel with depth ``(M,)`` (a nearest fill)."""
    from scipy.ndimage import distance_transform_edt

    d = depth.detach().cpu().numpy()
    have = d > 0
    if image_mask is not None:
        shows = image_mask.detach().cpu().numpy().astype(bool)
    else:
        shows = color.detach().cpu().numpy().max(-1) > 0
    hole = ~have & shows
    empty = torch.zeros(0, dtype=torch.long, device=depth.device)
    if not have.any() or not hole.any():
        return empty, torch.zeros(0, dtype=depth.dtype, device=depth.device)
    iy, ix = distance_transform_edt(~have, return_distances=False, return_indices=True)
    idx = np.flatnonzero(hole)
    fill = d[iy.reshape(-1)[idx], ix.reshape(-1)[idx]]
    return (torch.from_numpy(idx).to(depth.device),
            torch.from_numpy(np.ascontiguousarray(fill)).to(depth.device, depth.dtype))


def frame_points(kf: Keyframe, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """Up to ``n`` world points ``(n, 3)`` back-projected from random valid pixels of ``kf``."""
    if kf.n_valid == 0:
        return torch.zeros(0, 3, dtype=kf.pose.dtype, device=kf.pose.device)
    W = kf.intrinsics.width
    pick = kf.valid_idx[torch.randint(kf.n_valid, (n,), generator=generator).to(kf.depth.device)]
    uv = torch.stack([(pick % W), (pick // W)], -1).to(kf.pose.dtype)
    z = kf.depth.reshape(-1)[pick][:, None].to(kf.pose.dtype)
    K = kf.intrinsics.matrix_tensor(kf.pose.device, kf.pose.dtype)
    return transform_points(kf.pose, unproject(uv, z, K))


def overlap_ratios(points_w: torch.Tensor, keyframes: list[Keyframe]) -> torch.Tensor:
    """Fraction ``(K,)`` of ``points_w (N, 3)`` inside each keyframe's view frustum."""
    if not keyframes or points_w.numel() == 0:
        return torch.zeros(len(keyframes))
    poses = torch.stack([kf.pose for kf in keyframes]).to(points_w)
    intr = keyframes[0].intrinsics
    K = intr.matrix_tensor(points_w.device, points_w.dtype)
    pts = points_w[None].expand(len(keyframes), -1, -1)
    uv, z = world_to_pixels(pts, K, poses)
    inside = in_frustum(uv, z, intr.width, intr.height)
    return inside.float().mean(dim=1).cpu()


def select_window(
    keyframes: list[Keyframe],
    current: Keyframe,
    window: int,
    generator: torch.Generator | None = None,
    n_points: int = 256,
    n_global: int = 0,
) -> list[Keyframe]:
    """Active mapping window: the current frame, the latest keyframe and up to ``window - 2``
    keyframes drawn at random among those that see part of the current frame (NICE-SLAM),
    plus ``n_global`` more drawn from all other keyframes, seen from here or not.

    The random draw (not the top overlaps) is deliberate: over successive mapping calls it
    revisits every overlapping keyframe, which is what keeps older parts of the map from
    being forgotten. The global draw does the same for parts the camera has left (NICE-SLAM's
    global keyframe selection): their grid cells are shared with the current view's decoders
    and features only through the optimiser, and drift when never supervised again.
    """
    others = [kf for kf in keyframes if kf.index != current.index]
    if window <= 1 or not others:
        return [current]
    latest = max(others, key=lambda kf: kf.index)
    rest = [kf for kf in others if kf is not latest]
    chosen: list[Keyframe] = []
    if window > 2 and rest:
        ratios = overlap_ratios(frame_points(current, n_points, generator), rest)
        candidates = [kf for kf, r in zip(rest, ratios.tolist()) if r > 0]
        if candidates:
            order = torch.randperm(len(candidates), generator=generator).tolist()
            chosen = [candidates[i] for i in order[: window - 2]]
    if n_global > 0:
        taken = {id(kf) for kf in chosen}
        pool = [kf for kf in rest if id(kf) not in taken]
        order = torch.randperm(len(pool), generator=generator).tolist()
        chosen += [pool[i] for i in order[:n_global]]
    return sorted(chosen, key=lambda kf: kf.index) + [latest, current]


def is_keyframe(index: int, last_index: int | None, every: int, n_valid: int,
                min_valid: int) -> bool:
    """A frame ``every`` frames after the last keyframe (the first frame always) that has
    enough valid depth; a frame without depth passes the turn on to the next one."""
    due = last_index is None or index - last_index >= every
    return due and n_valid >= min_valid
