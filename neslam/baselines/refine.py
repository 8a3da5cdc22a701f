"""Windowed pose refinement for the ORB baseline (optional, ``ORBConfig.refine_window``).

The poses of the last few keyframes are refined jointly (the oldest one held fixed) by
minimising the reprojection error of features matched between every pair of keyframes in
the window. Each feature's 3D point comes from its own depth, so only poses are free: a
depth-anchored, structure-less bundle adjustment, small enough for scipy's least_squares.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import least_squares

from neslam.baselines.common import ratio_matches
from neslam.geometry import pose_inverse, project, se3_exp, transform_points


def _pair_matches(keyframes, ratio: float):
    pairs = []
    for i in range(len(keyframes)):
        for j in range(i + 1, len(keyframes)):
            m = ratio_matches(keyframes[i].desc, keyframes[j].desc, ratio)
            if len(m) >= 8:
                pairs.append((i, j, m))
    return pairs


def _residuals(X, keyframes, pairs, K, T0, inlier) -> np.ndarray:
    """Reprojection residuals ``(B, R)`` for a batch of parameter vectors ``X (B, 6 (W - 1))``.

    Batched so the finite-difference Jacobian costs one call, not one per parameter.
    """
    B, W = X.shape[0], len(keyframes)
    deltas = torch.cat([torch.zeros(B, 1, 6, dtype=torch.float64),
                        torch.from_numpy(X).reshape(B, W - 1, 6)], dim=1)
    T = torch.from_numpy(T0)[None] @ se3_exp(deltas)  # right perturbation of every pose
    T_inv = pose_inverse(T)
    res = []
    for (i, j, m), keep in zip(pairs, inlier):
        m = m[keep]
        # points of keyframe i seen in j, and of j seen in i: symmetric, no pair favoured
        for a, b, ia, ib in ((i, j, m[:, 0], m[:, 1]), (j, i, m[:, 1], m[:, 0])):
            p = torch.from_numpy(keyframes[a].pts_c[ia])[None].expand(B, -1, -1)
            q = transform_points(T_inv[:, b] @ T[:, a], p)
            uv = project(q, K)
            res.append((uv.numpy() - keyframes[b].uv[ib][None]).reshape(B, -1))
    return np.concatenate(res, axis=1) if res else np.zeros((B, 0))


def _jacobian(x, *args, h: float = 1e-6) -> np.ndarray:
    X = np.concatenate([x[None], x[None] + h * np.eye(len(x))])
    R = _residuals(X, *args)
    return ((R[1:] - R[0]) / h).T


def refine_window(keyframes, K: np.ndarray, cfg, max_nfev: int = 30) -> float:
    """Refine ``keyframes[1:]`` poses in place (``keyframes[0]`` fixed); returns the RMS
    reprojection error (px) after refinement, or NaN when there is too little to do."""
    if len(keyframes) < 2:
        return float("nan")
    pairs = _pair_matches(keyframes, cfg.ratio)
    if not pairs:
        return float("nan")
    Kt = torch.from_numpy(K)
    T0 = np.stack([kf.T_wc for kf in keyframes])
    x0 = np.zeros(6 * (len(keyframes) - 1))
    # Gross mismatches (repeated texture) are dropped before optimising, not just
    # down-weighted: with only pose parameters a few of them can still bend the window.
    px = 3.0 * cfg.reproj_px
    inlier = []
    for i, j, m in pairs:
        r = _residuals(x0[None], keyframes, [(i, j, m)], Kt, T0, [np.ones(len(m), bool)])[0]
        e = np.linalg.norm(r.reshape(2, len(m), 2), axis=-1).max(0)
        inlier.append(e < px)
    if sum(int(k.sum()) for k in inlier) < 12:
        return float("nan")
    args = (keyframes, pairs, Kt, T0, inlier)
    sol = least_squares(lambda x, *a: _residuals(x[None], *a)[0], x0, jac=_jacobian, args=args,
                        loss="huber", f_scale=cfg.reproj_px, max_nfev=max_nfev, method="trf")
    deltas = torch.from_numpy(np.concatenate([np.zeros(6), sol.x]).reshape(-1, 6))
    T = (torch.from_numpy(T0) @ se3_exp(deltas)).numpy()
    for kf, Tk in zip(keyframes, T):
        kf.T_wc = Tk
        kf.pts_w = transform_points(torch.from_numpy(Tk), torch.from_numpy(kf.pts_c)).numpy()
    return float(np.sqrt(np.mean(sol.fun**2)))
