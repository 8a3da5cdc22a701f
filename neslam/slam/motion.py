"""Camera motion between frames: the constant-velocity guess (scaled across dropped frames),
the jump test every pose estimate passes, and small pose perturbations."""

from __future__ import annotations

import torch

from neslam.geometry import orthonormalize, pose_distance, pose_inverse, se3_exp, se3_log

GAP_RATIO = 1.5  # a frame interval this much longer (or shorter) than the last: dropped frames


def constant_velocity(T_prev: torch.Tensor, T_prev2: torch.Tensor | None,
                      dt_ratio: float = 1.0) -> torch.Tensor:
    """Pose guess ``(4, 4)``: repeat the last relative motion, ``T_prev (T_prev2^-1 T_prev)``.

    ``dt_ratio`` is this frame's interval over the last one; where it departs from 1 by
    :data:`GAP_RATIO` (frames were dropped before this one, or before the last) the motion is
    scaled by it on SE(3), so the guess keeps the camera's velocity, not its step.
    """
    if T_prev2 is None:
        return T_prev.clone()
    rel = pose_inverse(T_prev2) @ T_prev
    if not 1 / GAP_RATIO < dt_ratio < GAP_RATIO:
        rel = se3_exp(float(dt_ratio) * se3_log(rel[None]))[0]
    return orthonormalize(T_prev @ rel)


def interval_ratio(stamps: list) -> float:
    """``(t_k - t_k-1) / (t_k-1 - t_k-2)`` of the last three timestamps (1 where undefined)."""
    if len(stamps) < 3 or not stamps[-2] - stamps[-3] > 0 or not stamps[-1] - stamps[-2] > 0:
        return 1.0
    return (stamps[-1] - stamps[-2]) / (stamps[-2] - stamps[-3])


def is_jump(T_a: torch.Tensor, T_b: torch.Tensor, max_translation: float,
            max_rotation_deg: float) -> bool:
    """Whether ``T_b (4, 4)`` lies beyond the jump limits (m, deg) of ``T_a (4, 4)``."""
    dt, dr = pose_distance(T_a, T_b)
    return dt > max_translation or dr > max_rotation_deg


def perturb_pose(T: torch.Tensor, xi) -> torch.Tensor:
    """``T exp(xi)`` for a ``(6,)`` tangent ``[v, w]`` (tests, robustness experiments)."""
    xi = torch.as_tensor(xi, dtype=T.dtype, device=T.device)
    return T @ se3_exp(xi[None])[0]
