"""Keypoint front end of the tracker: detection, ICP memory and online refinement (Sec. III-D).

One :class:`KeypointFrontend` per run owns a private copy of the shipped keypoint net. Per
frame it detects keypoints once (the tracking pixels and the ICP correspondences both come
from that one detection), remembers the tracked frame's keypoints for the next frame's ICP
term, and on every ``refine.every``-th keyframe refines the detector with
:class:`~neslam.nets.KeypointRefiner` on views rendered from the neural map.

It also remembers every keyframe's keypoints: with ``tracking.icp_keyframes`` > 0 the ICP term
moves those of the keyframes that see most of the current view into it too. A previous-frame
term only ties a pose to the last (tracked, so drifted) pose, like odometry; a keyframe seen
many frames ago ties it to an older pose and the drift between the two cancels.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np
import torch

from neslam.slam.pose_losses import KeypointTerm

KEYFRAME_MEMORY = 100  # keyframes whose keypoints are kept as ICP references (oldest dropped)


@dataclass
class Detections:
    """One frame's keypoints: all ``uv (M, 2)`` with ``desc (M, D)`` and prior ``depth (M,)``
    (0 = none), and the tracking subset ``track_uv (N, 2)`` (best scores with depth)."""

    uv: torch.Tensor
    desc: torch.Tensor
    depth: torch.Tensor
    track_uv: torch.Tensor


def select_tracking_keypoints(uv: torch.Tensor, depth: torch.Tensor, n: int, patch: int,
                              max_depth_step: float = 0.0, grid: int = 0,
                              uv_depth: torch.Tensor | None = None) -> torch.Tensor:
    """Indices (at most ``n``) of the tracking keypoints among detections ``uv (M, 2)``,
    sorted best first, on prior depth ``(H, W)``.

    A keypoint qualifies when its centre has depth and, with ``max_depth_step`` > 0, every
    pixel of its ``patch x patch`` patch has depth within that many metres of the centre's: a
    patch across a depth edge mixes two surfaces, and there both the sensor and the render are
    least reliable. With ``grid`` > 0 the image is cut into ``grid x grid`` cells and the best
    qualifying keypoint of each cell comes first (spread over the view, as ORB-SLAM buckets
    its features), then the rest by score. ``uv_depth (M,)``: the depth at ``uv`` where the
    caller has already sampled it.
    """
    from neslam.nets.keypoint_matching import sample_depth_nearest
    from neslam.slam.pose_losses import patch_offsets

    if uv.shape[0] == 0:
        return torch.zeros(0, dtype=torch.long, device=uv.device)
    d = sample_depth_nearest(depth, uv) if uv_depth is None else uv_depth
    ok = d > 0
    if max_depth_step > 0:
        off = patch_offsets(patch, uv.device).to(uv.dtype)
        dp = sample_depth_nearest(depth, (uv.round()[:, None] + off[None]).reshape(-1, 2))
        dp = dp.reshape(uv.shape[0], -1)
        ok &= ((dp > 0) & ((dp - d[:, None]).abs() <= max_depth_step)).all(1)
    idx = torch.nonzero(ok).flatten()
    if grid > 0:
        H, W = depth.shape
        cell = ((uv[idx, 1] * grid / H).long().clamp(0, grid - 1) * grid
                + (uv[idx, 0] * grid / W).long().clamp(0, grid - 1))
        first = torch.zeros_like(idx, dtype=torch.bool)
        seen: set[int] = set()
        for i, c in enumerate(cell.tolist()):  # idx is in score order
            if c not in seen:
                seen.add(c)
                first[i] = True
        idx = torch.cat([idx[first], idx[~first]])
    return idx[:n]


def pnp_ransac(points: np.ndarray, uv: np.ndarray, K: np.ndarray, px: float, min_inliers: int):
    """OpenCV's RANSAC PnP: ``R, t`` (camera of ``points (N, 3)`` -> camera of ``uv (N, 2)``)
    and the inlier mask, or None."""
    import cv2

    if len(points) < max(min_inliers, 6):
        return None
    ok, rvec, tvec, inl = cv2.solvePnPRansac(points.astype(np.float64), uv.astype(np.float64),
                                             K, None, iterationsCount=200,
                                             reprojectionError=px, confidence=0.999,
                                             flags=cv2.SOLVEPNP_EPNP)
    if not ok or inl is None or len(inl) < min_inliers:
        return None
    idx = inl[:, 0]
    ok, rvec, tvec = cv2.solvePnP(points[idx], uv[idx], K, None, rvec, tvec,
                                  useExtrinsicGuess=True, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        return None
    mask = np.zeros(len(points), bool)
    mask[idx] = True
    return cv2.Rodrigues(rvec)[0], tvec[:, 0], mask


class KeypointFrontend:
    """The keypoint part of tracking with a run's config sections: ``tracking`` (selection,
    ICP), ``refine`` (online refinement), ``render`` and ``output`` (the refinement's views
    of the map); ``seed`` seeds the refinement and the keypoint fit."""

    def __init__(self, tracking, refine, render, output, seed: int = 0, device="cpu",
                 net=None):
        from neslam.nets import KeypointNet, KeypointRefiner

        self.tracking, self.refine, self.render, self.output = tracking, refine, render, output
        self.seed = seed
        self.net = net if net is not None else KeypointNet.from_pretrained(device=device)
        self.refiner = None
        if refine.enabled:
            self.refiner = KeypointRefiner(self.net, n_views=refine.views,
                                           rot_deg=refine.rot_deg, trans_m=refine.trans_m,
                                           steps=refine.steps, lr=refine.lr, seed=seed,
                                           train=refine.train)
        self.prev: KeypointTerm | None = None
        self.prev_index: int | None = None
        self.keyframe_terms: list[tuple[int, KeypointTerm]] = []  # (frame index, keypoints)
        self.reference_counts: list[int] = []  # keyframe ICP terms per tracked frame
        self.fallbacks: list[int] = []  # frames tracked on random pixels (too few keypoints)
        self.refinements: list[dict] = []
        self.init_failures: list[int] = []  # frames whose keypoint fit failed (motion model)
        self._keyframes_seen = 0
        self.detect_seconds = 0.0
        self.refine_seconds = 0.0

    @classmethod
    def from_config(cls, cfg, device="cpu", net=None) -> KeypointFrontend:
        """The front end of a whole ``SLAMConfig`` (it keeps the sections it reads)."""
        return cls(cfg.tracking, cfg.refine, cfg.render, cfg.output, cfg.seed, device, net)

    def detect(self, color: torch.Tensor, depth: torch.Tensor) -> Detections:
        """Keypoints of a frame: colour ``(H, W, 3)``, prior depth ``(H, W)``."""
        from neslam.nets.keypoint_matching import sample_depth_nearest

        c = self.tracking
        t0 = time.perf_counter()
        det = self.net.detect(color, k=c.icp_keypoints, threshold=c.keypoint_threshold,
                              nms_radius=c.keypoint_nms, border=max(c.edge, 4))
        dev = depth.device
        uv, desc = det["uv"].to(dev), det["desc"].to(dev)
        d = sample_depth_nearest(depth, uv)
        # detections come sorted by score: the best qualifying n are the tracking pixels
        keep = select_tracking_keypoints(uv, depth, c.n_keypoints, c.patch_size,
                                         c.keypoint_max_depth_step, c.keypoint_grid, d)
        self.detect_seconds += time.perf_counter() - t0
        return Detections(uv, desc, d, uv[keep])

    def target_parts(self, det: Detections, index: int):
        """``(keypoints or None, icp term or None)`` for a :class:`TrackTarget`."""
        c = self.tracking
        kps = det.track_uv
        if kps.shape[0] < max(c.min_keypoints, 1):
            self.fallbacks.append(index)
            kps = None
        icp = None
        if self.prev is not None and c.icp_weight > 0 and det.uv.shape[0] > 0:
            icp = replace(self.prev, cur_uv=det.uv, cur_desc=det.desc)
        return kps, icp

    def initial_guess(self, det: Detections, guess: torch.Tensor, K: torch.Tensor):
        """The ICP term's minimiser in closed form, as the starting pose of tracking.

        Previous keypoints projected at ``guess (4, 4)`` are matched (best descriptor within
        ``icp_radius`` px, as L_ICP matches); both ends have depth, so a RANSAC rigid fit
        of the 3-D pairs gives the relative pose. Returns ``(pose (4, 4), n_inliers)``, or
        ``(None, n)`` when the fit has too few inliers (the constant-velocity guess stays).
        """
        from neslam.geometry import pose_inverse, ransac_rigid, unproject
        from neslam.nets.keypoint_matching import match_projections, project_keypoints

        c, p = self.tracking, self.prev
        if p is None or det.uv.shape[0] < 3 or p.prev_uv.shape[0] < 3:
            return None, 0
        T_cur_prev = pose_inverse(guess.float()) @ p.prev_pose
        proj, ok = project_keypoints(p.prev_uv, p.prev_depth, T_cur_prev, K)
        # both ends need depth for the 3-D fit; twice L_ICP's radius, as the guess is rougher
        radius = 2 * c.icp_radius if c.icp_radius > 0 else c.icp_max_px
        j, found = match_projections(proj, det.uv, p.prev_desc, det.desc, radius,
                                     c.icp_min_similarity, det.depth > 0)
        ok &= found
        if int(ok.sum()) < max(c.init_min_inliers, 3):
            return None, int(ok.sum())
        src = unproject(p.prev_uv[ok], p.prev_depth[ok][:, None], K)
        if c.init_method == "pnp":
            fit = pnp_ransac(src.double().cpu().numpy(), det.uv[j[ok]].double().cpu().numpy(),
                             K.double().cpu().numpy(), c.init_px, c.init_min_inliers)
        else:
            dst = unproject(det.uv[j[ok]], det.depth[j[ok]][:, None], K)
            fit = ransac_rigid(src.double().cpu().numpy(), dst.double().cpu().numpy(),
                               c.init_threshold, min_inliers=c.init_min_inliers,
                               seed=self.seed)
        if fit is None:
            return None, 0
        R, t, inl = fit
        T = torch.eye(4, dtype=torch.float64)
        T[:3, :3], T[:3, 3] = torch.from_numpy(R), torch.from_numpy(t)
        pose = p.prev_pose.double().cpu() @ pose_inverse(T)
        return pose.to(guess), int(inl.sum())

    @staticmethod
    def _term(det: Detections, pose: torch.Tensor) -> KeypointTerm:
        ok = det.depth > 0
        return KeypointTerm(det.uv[ok], det.depth[ok], det.desc[ok],
                            pose.detach().float().to(det.uv.device), det.uv[:0], det.desc[:0])

    def remember(self, det: Detections, pose: torch.Tensor, index: int | None = None) -> None:
        """Keep a tracked frame's keypoints (those with depth) for the next ICP term."""
        self.prev = self._term(det, pose)
        self.prev_index = index

    def remember_keyframe(self, det: Detections, pose: torch.Tensor, index: int) -> None:
        """Keep a keyframe's keypoints (those with depth) as a later ICP reference."""
        self.keyframe_terms.append((index, self._term(det, pose)))
        del self.keyframe_terms[:-KEYFRAME_MEMORY]

    def move_frames(self, poses: dict) -> None:
        """New camera-to-world poses ``{frame index: (4, 4)}`` of remembered frames (bundle
        adjustment moved them)."""
        if self.prev is not None and self.prev_index in poses:
            self.prev.prev_pose = poses[self.prev_index].float().to(self.prev.prev_pose.device)
        for index, term in self.keyframe_terms:
            if index in poses:
                term.prev_pose = poses[index].float().to(term.prev_pose.device)

    def reference_terms(self, det: Detections, guess: torch.Tensor, K: torch.Tensor,
                        width: int, height: int) -> list[KeypointTerm]:
        """ICP terms of the ``tracking.icp_keyframes`` remembered keyframes that see most of
        the current view: most of their keypoints land inside it at ``guess (4, 4)``; at
        least ``tracking.min_keypoints`` must (the previous frame is not one of them: it has
        its own term)."""
        from neslam.geometry import pose_inverse
        from neslam.nets.homographies import inside_image
        from neslam.nets.keypoint_matching import project_keypoints

        c = self.tracking
        if c.icp_keyframes <= 0 or c.icp_weight <= 0 or det.uv.shape[0] == 0:
            return []
        T_cw = pose_inverse(guess.float())
        scored = []
        for index, k in self.keyframe_terms:
            if index == self.prev_index or k.prev_uv.shape[0] == 0:
                continue
            proj, ok = project_keypoints(k.prev_uv, k.prev_depth, T_cw @ k.prev_pose, K)
            scored.append((int((ok & inside_image(proj, height, width)).sum()), index, k))
        scored.sort(key=lambda s: (s[0], s[1]), reverse=True)  # ties: the newer keyframe
        refs = [replace(k, cur_uv=det.uv, cur_desc=det.desc)
                for n, _, k in scored[: c.icp_keyframes] if n >= max(c.min_keypoints, 1)]
        self.reference_counts.append(len(refs))
        return refs

    def maybe_refine(self, kf, field) -> dict | None:
        """Refine the detector on keyframe ``kf`` if it is its turn; returns the losses."""
        if self.refiner is None:
            return None
        self._keyframes_seen += 1
        if (self._keyframes_seen - 1) % self.refine.every:
            return None
        from neslam.nets.keypoint_refiner import field_render_fn

        t0 = time.perf_counter()
        o, r = self.output, self.render
        render = field_render_fn(field, r.near, r.far, scale=self.refine.scale,
                                 chunk=o.render_chunk, n_strat=o.render_strat,
                                 n_surface=o.render_surface,
                                 prior_passes=self.refine.render_passes,
                                 prior_from=((kf.depth, kf.pose, kf.intrinsics)
                                             if self.refine.warped_prior else None))
        stats = self.refiner.refine(kf.color, kf.depth, kf.pose.double().cpu(), kf.intrinsics,
                                    render)
        stats["frame"] = kf.index
        stats["seconds"] = time.perf_counter() - t0
        self.refine_seconds += stats["seconds"]
        self.refinements.append(stats)
        return stats

    def summary(self) -> dict:
        ref = self.refinements
        out = {"fallback_frames": list(self.fallbacks), "refinements": len(ref),
               "detect_s": self.detect_seconds, "refine_s": self.refine_seconds,
               "init_failed_frames": list(self.init_failures)}
        if self.reference_counts:
            out["icp_keyframe_terms_mean"] = float(np.mean(self.reference_counts))
        if ref:
            out["refine_loss_first"] = [ref[0]["loss_before"], ref[0]["loss_after"]]
            out["refine_loss_last"] = [ref[-1]["loss_before"], ref[-1]["loss_after"]]
        return out
