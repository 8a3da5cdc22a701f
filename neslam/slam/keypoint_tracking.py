"""Keypoint front end of the tracker: detection, ICP memory and online refinement (Sec. III-D).

One :class:`KeypointFrontend` per run owns a private copy of the shipped keypoint net. Per
frame it detects keypoints once (the tracking pixels and the ICP correspondences both come
from that one detection), remembers the tracked frame's keypoints for the next frame's ICP
term, and on every ``refine.every``-th keyframe refines the detector with
:class:`~neslam.nets.KeypointRefiner` on views rendered from the neural map.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from neslam.slam.tracker import KeypointTerm


@dataclass
class Detections:
    """One frame's keypoints: all ``uv (M, 2)`` with ``desc (M, D)`` and prior ``depth (M,)``
    (0 = none), and the tracking subset ``track_uv (N, 2)`` (best scores with depth)."""

    uv: torch.Tensor
    desc: torch.Tensor
    depth: torch.Tensor
    track_uv: torch.Tensor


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
    """``cfg`` is the whole :class:`~neslam.slam.config.SLAMConfig`."""

    def __init__(self, cfg, device="cpu", net=None):
        from neslam.nets import KeypointNet, KeypointRefiner

        self.cfg = cfg
        self.net = net if net is not None else KeypointNet.from_pretrained(device=device)
        r = cfg.refine
        self.refiner = None
        if r.enabled:
            self.refiner = KeypointRefiner(self.net, n_views=r.views, rot_deg=r.rot_deg,
                                           trans_m=r.trans_m, steps=r.steps, lr=r.lr,
                                           seed=cfg.seed, train=r.train)
        self.prev: KeypointTerm | None = None
        self.fallbacks: list[int] = []  # frames tracked on random pixels (too few keypoints)
        self.refinements: list[dict] = []
        self.init_failures: list[int] = []  # frames whose keypoint fit failed (motion model)
        self._keyframes_seen = 0
        self.detect_seconds = 0.0
        self.refine_seconds = 0.0

    def detect(self, color: torch.Tensor, depth: torch.Tensor) -> Detections:
        """Keypoints of a frame: colour ``(H, W, 3)``, prior depth ``(H, W)``."""
        from neslam.nets.keypoint_matching import sample_depth_nearest

        c = self.cfg.tracking
        t0 = time.perf_counter()
        det = self.net.detect(color, k=c.icp_keypoints, threshold=c.keypoint_threshold,
                              nms_radius=c.keypoint_nms, border=max(c.edge, 4))
        dev = depth.device
        uv, desc = det["uv"].to(dev), det["desc"].to(dev)
        d = sample_depth_nearest(depth, uv)
        self.detect_seconds += time.perf_counter() - t0
        # detections come sorted by score: the first n with depth are the tracking pixels
        return Detections(uv, desc, d, uv[d > 0][: c.n_keypoints])

    def target_parts(self, det: Detections, index: int):
        """``(keypoints or None, icp term or None)`` for a :class:`TrackTarget`."""
        c = self.cfg.tracking
        kps = det.track_uv
        if kps.shape[0] < max(c.min_keypoints, 1):
            self.fallbacks.append(index)
            kps = None
        icp = None
        if self.prev is not None and c.icp_weight > 0 and det.uv.shape[0] > 0:
            p = self.prev
            icp = KeypointTerm(p.prev_uv, p.prev_depth, p.prev_desc, p.prev_pose,
                               det.uv, det.desc)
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

        c, p = self.cfg.tracking, self.prev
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
                               seed=self.cfg.seed)
        if fit is None:
            return None, 0
        R, t, inl = fit
        T = torch.eye(4, dtype=torch.float64)
        T[:3, :3], T[:3, 3] = torch.from_numpy(R), torch.from_numpy(t)
        pose = p.prev_pose.double().cpu() @ pose_inverse(T)
        return pose.to(guess), int(inl.sum())

    def remember(self, det: Detections, pose: torch.Tensor) -> None:
        """Keep a tracked frame's keypoints (those with depth) for the next ICP term."""
        ok = det.depth > 0
        self.prev = KeypointTerm(det.uv[ok], det.depth[ok], det.desc[ok],
                                 pose.detach().float().to(det.uv.device), det.uv[:0],
                                 det.desc[:0])

    def maybe_refine(self, kf, field) -> dict | None:
        """Refine the detector on keyframe ``kf`` if it is its turn; returns the losses."""
        if self.refiner is None:
            return None
        self._keyframes_seen += 1
        if (self._keyframes_seen - 1) % self.cfg.refine.every:
            return None
        from neslam.nets.keypoint_refiner import field_render_fn

        t0 = time.perf_counter()
        o, r = self.cfg.output, self.cfg.render
        render = field_render_fn(field, r.near, r.far, scale=self.cfg.refine.scale,
                                 chunk=o.render_chunk, n_strat=o.render_strat,
                                 n_surface=o.render_surface)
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
        if ref:
            out["refine_loss_first"] = [ref[0]["loss_before"], ref[0]["loss_after"]]
            out["refine_loss_last"] = [ref[-1]["loss_before"], ref[-1]["loss_after"]]
        return out
