"""Descriptor matching and the ICP-style keypoint reprojection loss of NeSLAM tracking.

``keypoint_icp_loss`` is L_ICP (paper Sec. III-E): previous-frame keypoints are lifted with
the previous depth, moved by the current pose estimate, projected into the current frame
and compared in pixels (L1) with their matched current keypoints. It is differentiable
w.r.t. ``T_cur_prev`` through :mod:`neslam.geometry`. ``keypoint_icp_pairs`` hands out the
pairs it keeps, for solvers that need the residuals themselves (Gauss-Newton tracking).
"""

from __future__ import annotations

import torch

from neslam.errors import ShapeError
from neslam.geometry import project, transform_points, unproject


def mutual_nn_match(
    desc_a: torch.Tensor, desc_b: torch.Tensor, max_distance: float | None = 0.9
) -> torch.Tensor:
    """Mutual nearest neighbours of unit descriptors ``(N, D)`` and ``(M, D)``.

    Returns ``(P, 2)`` long index pairs ``(i_a, j_b)``; ``max_distance`` (Euclidean,
    unit vectors: ``sqrt(2 - 2 cos)``) rejects weak pairs.
    """
    if desc_a.dim() != 2 or desc_b.dim() != 2 or desc_a.shape[1] != desc_b.shape[1]:
        raise ShapeError(f"descriptors must be (N, D) and (M, D), got {desc_a.shape}, "
                         f"{desc_b.shape}")
    if desc_a.shape[0] == 0 or desc_b.shape[0] == 0:
        return torch.zeros(0, 2, dtype=torch.long, device=desc_a.device)
    sim = desc_a @ desc_b.t()
    ab = sim.argmax(1)
    ba = sim.argmax(0)
    i = torch.arange(desc_a.shape[0], device=desc_a.device)
    keep = ba[ab] == i
    if max_distance is not None:
        dist = torch.sqrt(torch.clamp(2 - 2 * sim[i, ab], min=0))
        keep &= dist <= max_distance
    return torch.stack([i[keep], ab[keep]], 1)


def sample_depth_nearest(depth: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Depth ``(H, W)`` at pixels ``(N, 2)`` (nearest pixel; 0 outside the image)."""
    H, W = depth.shape
    u = uv[:, 0].round().long()
    v = uv[:, 1].round().long()
    ok = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    out = torch.zeros(uv.shape[0], dtype=depth.dtype, device=depth.device)
    out[ok] = depth[v[ok], u[ok]]
    return out


def project_keypoints(
    kp_uv: torch.Tensor, depth: torch.Tensor, T_dst_src: torch.Tensor, K: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Move source keypoints ``(N, 2)`` with per-point depth ``(N,)`` into a destination view.

    Returns the destination pixels ``(N, 2)`` and a mask ``(N,)`` of points with depth and
    in front of the destination camera.
    """
    pts = unproject(kp_uv, depth[:, None], K)
    pts_dst = transform_points(T_dst_src, pts)
    uv = project(pts_dst, K)
    return uv, (depth > 0) & (pts_dst[:, 2] > 1e-3)


def match_projections(
    proj: torch.Tensor,
    cur_uv: torch.Tensor,
    desc_prev: torch.Tensor | None = None,
    desc_cur: torch.Tensor | None = None,
    radius: float | None = None,
    min_similarity: float | None = None,
    cur_valid: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The ICP correspondence step: a current keypoint for each projected previous one.

    Args:
        proj: ``(N, 2)`` previous keypoints projected into the current frame.
        cur_uv: ``(M, 2)`` current keypoints (M >= 1).
        desc_prev, desc_cur: ``(N, D)`` / ``(M, D)`` unit descriptors, or None.
        radius: with descriptors, the match is the current keypoint of highest descriptor
            similarity within ``radius`` pixels; otherwise the nearest one.
        min_similarity: with descriptors, pairs whose cosine is below it are rejected;
            ``-1`` or less rejects nothing (no cosine is lower), like None.
        cur_valid: ``(M,)`` bool; in radius mode, only these current keypoints qualify.

    Returns:
        ``j (N,)`` long indices into ``cur_uv`` and ``ok (N,)`` bool (a match was found and
        passed the descriptor check).
    """
    have_desc = desc_prev is not None and desc_cur is not None
    if have_desc and (desc_prev.shape[0] != proj.shape[0] or desc_cur.shape[0] != cur_uv.shape[0]):
        raise ShapeError(f"descriptors {tuple(desc_prev.shape)}, {tuple(desc_cur.shape)} "
                         f"do not match the keypoints")
    dtype = proj.dtype
    dist = torch.cdist(proj, cur_uv.to(dtype))
    ok = torch.ones(proj.shape[0], dtype=torch.bool, device=proj.device)
    if have_desc and radius is not None:
        sim_all = desc_prev.to(dtype) @ desc_cur.to(dtype).t()
        near = dist <= radius
        if cur_valid is not None:
            near = near & cur_valid[None]
        j = torch.where(near, sim_all, torch.full_like(sim_all, -3.0)).argmax(1)
        ok = ok & near.any(1)
    else:
        j = dist.argmin(1)
    if min_similarity is not None and min_similarity > -1 and have_desc:
        sim = (desc_prev.to(dtype) * desc_cur.to(dtype)[j]).sum(-1)
        ok = ok & (sim >= min_similarity)
    return j, ok


def keypoint_icp_pairs(
    kp_prev_uv: torch.Tensor,
    depth_prev: torch.Tensor,
    kp_cur_uv: torch.Tensor,
    T_cur_prev: torch.Tensor,
    K: torch.Tensor,
    match_idx: torch.Tensor | None = None,
    max_px: float | None = None,
    desc_prev: torch.Tensor | None = None,
    desc_cur: torch.Tensor | None = None,
    min_similarity: float | None = None,
    radius: float | None = None,
    trim: float | None = None,
) -> torch.Tensor:
    """Matched keypoint pairs of L_ICP: previous keypoints moved into the current camera.

    Args:
        kp_prev_uv: ``(N, 2)`` previous-frame keypoints.
        depth_prev: ``(H, W)`` previous depth image, or ``(N,)`` depths of the keypoints.
        kp_cur_uv: ``(M, 2)`` current-frame keypoints.
        T_cur_prev: ``(4, 4)`` previous-camera -> current-camera transform (differentiable).
        K: ``(3, 3)`` camera matrix.
        match_idx: ``(P, 2)`` pairs ``(i_prev, j_cur)`` (e.g. :func:`mutual_nn_match`);
            ``None`` matches each projection to the nearest current keypoint in pixels,
            the ICP correspondence step.
        max_px: pairs farther apart than this after projection are ignored (outliers).
        desc_prev, desc_cur: ``(N, D)`` / ``(M, D)`` unit descriptors; with
            ``min_similarity``, a nearest-pixel pair whose descriptors' cosine is below it is
            dropped (the descriptor check of the correspondence step).
        radius: with descriptors, the match of a projection is the current keypoint of
            highest descriptor similarity within ``radius`` pixels, not the nearest one
            (measured on tum_fr1_rpy_200 at 320x240, 8.6 px median motion between frames:
            69 % correct within 24 px against 58 % for the nearest keypoint).
        trim: keep only this fraction of the pairs, those of smallest error (a trimmed
            mean): about a third of the matches are wrong, and in a plain mean they
            dominate, pulling the pose in random directions.

    Returns:
        the kept pairs: their points in the current camera ``(P, 3)`` (differentiable
        w.r.t. ``T_cur_prev``) and the matched current keypoints ``(P, 2)``.
    """
    if kp_prev_uv.dim() != 2 or kp_prev_uv.shape[-1] != 2:
        raise ShapeError(f"kp_prev_uv must be (N, 2), got {tuple(kp_prev_uv.shape)}")
    if kp_cur_uv.dim() != 2 or kp_cur_uv.shape[-1] != 2:
        raise ShapeError(f"kp_cur_uv must be (M, 2), got {tuple(kp_cur_uv.shape)}")
    if T_cur_prev.shape[-2:] != (4, 4):
        raise ShapeError(f"T_cur_prev must be (4, 4), got {tuple(T_cur_prev.shape)}")
    dtype = T_cur_prev.dtype
    kp_prev_uv, kp_cur_uv, K = kp_prev_uv.to(dtype), kp_cur_uv.to(dtype), K.to(dtype)
    if depth_prev.dim() == 2:
        d = sample_depth_nearest(depth_prev.to(dtype), kp_prev_uv)
    elif depth_prev.shape == kp_prev_uv.shape[:1]:
        d = depth_prev.to(dtype)
    else:
        raise ShapeError(f"depth_prev must be (H, W) or (N,), got {tuple(depth_prev.shape)}")
    T = T_cur_prev[0] if T_cur_prev.dim() == 3 else T_cur_prev
    none = (torch.zeros(0, 3, dtype=dtype, device=T.device) + T.sum() * 0.0,
            torch.zeros(0, 2, dtype=dtype, device=T.device))
    if match_idx is None:
        if kp_cur_uv.shape[0] == 0:
            return none
        pts = transform_points(T, unproject(kp_prev_uv, d[:, None], K))
        ok = (d > 0) & (pts[:, 2] > 1e-3)
        # correspondence search is not differentiated: the pose moves the projections only
        j, found = match_projections(project(pts, K).detach(), kp_cur_uv, desc_prev,
                                     desc_cur, radius, min_similarity)
        ok = ok & found
    else:
        i, j = match_idx[:, 0].long(), match_idx[:, 1].long()
        pts = transform_points(T, unproject(kp_prev_uv[i], d[i, None], K))
        ok = (d[i] > 0) & (pts[:, 2] > 1e-3)
    target = kp_cur_uv[j]
    err = (project(pts, K).detach() - target).abs().sum(-1)
    if max_px is not None:
        ok = ok & (err <= max_px)
    if not bool(ok.any()):
        return none
    idx = torch.nonzero(ok, as_tuple=False)[:, 0]
    if trim is not None and idx.numel() > 1:
        keep = max(1, int(round(trim * idx.numel())))
        idx = idx[torch.topk(err[idx], keep, largest=False).indices]
    return pts[idx], target[idx]


def keypoint_icp_loss(kp_prev_uv: torch.Tensor, depth_prev: torch.Tensor,
                      kp_cur_uv: torch.Tensor, T_cur_prev: torch.Tensor, K: torch.Tensor,
                      match_idx: torch.Tensor | None = None, **kw) -> torch.Tensor:
    """Mean L1 pixel error of matched keypoints after reprojection (the paper's L_ICP).

    Arguments as :func:`keypoint_icp_pairs`. Returns a scalar in pixels (0 with no valid
    pair, still attached to the graph).
    """
    pts, target = keypoint_icp_pairs(kp_prev_uv, depth_prev, kp_cur_uv, T_cur_prev, K,
                                     match_idx, **kw)
    if pts.shape[0] == 0:
        return pts.sum() * 0.0
    return (project(pts, K.to(pts)) - target).abs().sum(-1).mean()
