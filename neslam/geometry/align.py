"""Closed-form point-set alignment (Horn / Umeyama), as used for ATE.

Pure numpy float64: evaluation code wants exact, not differentiable, answers.
"""

from __future__ import annotations

import numpy as np

from neslam.errors import ShapeError


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = False):
    """Least-squares ``s, R, t`` with ``dst ~= s * R @ src + t`` (Umeyama 1991).

    Args:
        src, dst: ``(N, 3)`` corresponding points, N >= 3 (not all collinear for a unique R).
        with_scale: estimate s (Sim(3)); otherwise s = 1 (SE(3), Horn's problem).

    Returns:
        ``(s, R (3, 3), t (3,))``.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise ShapeError(f"umeyama needs two (N, 3) arrays, got {src.shape} and {dst.shape}")
    if src.shape[0] < 3:
        raise ShapeError(f"umeyama needs at least 3 points, got {src.shape[0]}")
    if not (np.isfinite(src).all() and np.isfinite(dst).all()):
        raise ShapeError("umeyama inputs contain non-finite values")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    n = src.shape[0]
    cov = xd.T @ xs / n
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    if with_scale:
        var_s = (xs**2).sum() / n
        s = float(np.trace(np.diag(D) @ S) / var_s) if var_s > 0 else 1.0
    else:
        s = 1.0
    t = mu_d - s * R @ mu_s
    return s, R, t


def horn(src: np.ndarray, dst: np.ndarray):
    """Rigid alignment ``R, t`` (no scale)."""
    _, R, t = umeyama(src, dst, with_scale=False)
    return R, t


def similarity_matrix(s: float, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``(4, 4)`` matrix of ``x -> s R x + t``."""
    T = np.eye(4)
    T[:3, :3] = s * R
    T[:3, 3] = t
    return T


def apply_similarity(s: float, R: np.ndarray, t: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Align camera-to-world poses ``(N, 4, 4)``: positions scaled, orientations rotated."""
    out = np.array(poses, dtype=np.float64, copy=True)
    out[:, :3, :3] = R @ out[:, :3, :3]
    out[:, :3, 3] = (s * (R @ out[:, :3, 3].T)).T + t
    return out


def ransac_rigid(src: np.ndarray, dst: np.ndarray, threshold: float, iters: int = 200,
                 min_inliers: int = 3, seed: int = 0):
    """Rigid ``R, t`` with ``dst ~= R @ src + t`` robust to wrong correspondences.

    RANSAC on minimal 3-point samples, scored by the number of pairs within ``threshold``
    (same unit as the points), then Umeyama on the best sample's inliers, re-scored.

    Args:
        src, dst: ``(N, 3)`` putative correspondences.

    Returns:
        ``(R (3, 3), t (3,), inliers (N,) bool)``, or ``None`` when N < 3 or no model
        reaches ``min_inliers``.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise ValueError(f"src and dst must both be (N, 3), got {src.shape}, {dst.shape}")
    n = len(src)
    if n < 3:
        return None
    rng = np.random.default_rng(seed)
    best = None
    for _ in range(iters):
        idx = rng.choice(n, 3, replace=False)
        a = src[idx]
        # nearly collinear samples give an ill-defined rotation
        if np.linalg.norm(np.cross(a[1] - a[0], a[2] - a[0])) < 1e-6:
            continue
        _, R, t = umeyama(a, dst[idx])
        inl = np.linalg.norm(src @ R.T + t - dst, axis=1) < threshold
        if best is None or inl.sum() > best.sum():
            best = inl
    if best is None or best.sum() < max(min_inliers, 3):
        return None
    for _ in range(2):  # refit on the inliers, then re-score
        _, R, t = umeyama(src[best], dst[best])
        inl = np.linalg.norm(src @ R.T + t - dst, axis=1) < threshold
        if inl.sum() < 3:
            break
        best = inl
    if best.sum() < max(min_inliers, 3):
        return None
    return R, t, best
