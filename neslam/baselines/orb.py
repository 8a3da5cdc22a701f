"""ORB RGB-D feature odometry: the tracker a user reaches for first.

Per frame: ORB keypoints, Hamming matching (ratio test) against a small local map made of
the 3D points of the last few keyframes, PnP + RANSAC seeded by a constant-velocity
prediction, Levenberg-Marquardt refinement on the inliers. A keyframe is inserted when the
inliers drop or the camera moved far enough from the last one. A frame that cannot be
tracked is relocalised against older keyframes or, failing that, coasts on the motion
model and is counted lost.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from neslam.baselines.common import ratio_matches
from neslam.data.frame import RGBDFrame
from neslam.errors import ConfigError
from neslam.geometry import pose_inverse, so3_exp, so3_log, transform_points, unproject
from neslam.odometry.motion import MotionModel, frame_usable, gray_u8, relative_motion


@dataclass
class ORBConfig:
    n_features: int = 1500
    fast_threshold: int = 7  # synthetic and Kinect textures are low contrast
    patch_size: int = 31  # at 640 px width; scaled with the image so small frames keep features
    ratio: float = 0.7  # Lowe ratio test
    local_keyframes: int = 3  # keyframes whose points form the local map
    reloc_keyframes: int = 10  # keyframes tried when the local map fails
    min_inliers: int = 25
    reproj_px: float = 3.0  # RANSAC threshold at 320 px width; scaled with the image
    kf_inlier_ratio: float = 0.6  # new keyframe when inliers < ratio * inliers right after last kf
    kf_translation: float = 0.10  # m
    kf_rotation: float = 10.0  # deg
    max_step_translation: float = 0.3  # m per frame; more is a wrong PnP solution
    reinit_after: int = 5  # consecutive lost frames before a keyframe is forced at the prediction
    min_depth: float = 0.1
    max_depth: float = 8.0
    refine_window: int = 0  # >0: windowed pose refinement over that many keyframes
    seed: int = 0

    def validate(self) -> None:
        if self.n_features < 50:
            raise ConfigError("orb.n_features", f"must be >= 50, got {self.n_features}")
        if not 0 < self.ratio <= 1:
            raise ConfigError("orb.ratio", f"must be in (0, 1], got {self.ratio}")
        if self.min_inliers < 6:
            raise ConfigError("orb.min_inliers", f"PnP needs >= 6, got {self.min_inliers}")
        if self.local_keyframes < 1:
            raise ConfigError("orb.local_keyframes", f"must be >= 1, got {self.local_keyframes}")


@dataclass
class Keyframe:
    index: int
    T_wc: np.ndarray
    uv: np.ndarray  # (M, 2) pixels of features with valid depth
    desc: np.ndarray  # (M, 32) uint8
    pts_c: np.ndarray  # (M, 3) camera-frame points
    pts_w: np.ndarray  # (M, 3) world points


def features_with_depth(frame: RGBDFrame, orb, cfg: ORBConfig):
    """ORB features with valid depth: ``uv (M, 2)``, ``desc (M, 32)``, ``pts_c (M, 3)``."""
    kps, desc = orb.detectAndCompute(gray_u8(frame), None)
    if desc is None or len(kps) == 0:
        return np.zeros((0, 2)), np.zeros((0, 32), np.uint8), np.zeros((0, 3))
    uv = np.array([k.pt for k in kps], dtype=np.float64)
    ui = np.clip(np.round(uv[:, 0]).astype(int), 0, frame.width - 1)
    vi = np.clip(np.round(uv[:, 1]).astype(int), 0, frame.height - 1)
    z = frame.depth[vi, ui].astype(np.float64)
    ok = (z > cfg.min_depth) & (z < cfg.max_depth)
    K = torch.from_numpy(frame.intrinsics.matrix())
    pts = unproject(torch.from_numpy(uv[ok]), torch.from_numpy(z[ok, None]), K).numpy()
    return uv[ok], desc[ok], pts


def pnp(pts_w: np.ndarray, uv: np.ndarray, K: np.ndarray, T_guess: np.ndarray, px: float,
        seed: int) -> tuple[np.ndarray | None, np.ndarray]:
    """Camera-to-world pose from world points ``(P, 3)`` seen at pixels ``(P, 2)``.

    Returns ``(T_wc or None, inlier indices)``.
    """
    if len(pts_w) < 6:
        return None, np.zeros(0, dtype=int)
    T_cw = pose_inverse(torch.from_numpy(T_guess)).numpy()
    rvec = so3_log(torch.from_numpy(T_cw[None, :3, :3]))[0].numpy().reshape(3, 1)
    tvec = T_cw[:3, 3].reshape(3, 1).copy()
    cv2.setRNGSeed(seed)
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        pts_w, uv, K, None, rvec, tvec, useExtrinsicGuess=True, iterationsCount=200,
        reprojectionError=px, confidence=0.999, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok or inl is None or len(inl) < 6:
        return None, np.zeros(0, dtype=int)
    inl = inl.reshape(-1)
    rvec, tvec = cv2.solvePnPRefineLM(pts_w[inl], uv[inl], K, None, rvec, tvec)
    R = so3_exp(torch.from_numpy(rvec.reshape(1, 3)))[0].numpy()
    T_cw = np.eye(4)
    T_cw[:3, :3], T_cw[:3, 3] = R, tvec.reshape(3)
    return pose_inverse(torch.from_numpy(T_cw)).numpy(), inl


class ORBOdometry:
    """Frame-by-frame ORB RGB-D tracker. ``track(frame) -> (T_wc (4, 4), tracked: bool)``."""

    def __init__(self, cfg: ORBConfig | None = None):
        self.cfg = cfg or ORBConfig()
        self.cfg.validate()
        self.orb = None
        self.orb_width = None
        self.keyframes: list[Keyframe] = []
        self.motion = MotionModel()
        self.kf_inliers: int | None = None
        self.n_lost_run = 0
        self.n_reloc = 0
        self.n_refined = 0

    # --- keyframes ------------------------------------------------------------------------
    def _add_keyframe(self, frame: RGBDFrame, T_wc: np.ndarray, uv, desc, pts_c) -> None:
        pts_w = transform_points(torch.from_numpy(T_wc), torch.from_numpy(pts_c)).numpy()
        self.keyframes.append(Keyframe(frame.index, T_wc.copy(), uv, desc, pts_c, pts_w))
        self.kf_inliers = None  # set by the first frame tracked against this keyframe
        if self.cfg.refine_window > 1 and len(self.keyframes) >= 3:
            from neslam.baselines.refine import refine_window

            refine_window(self.keyframes[-self.cfg.refine_window:], frame.intrinsics.matrix(),
                          self.cfg)
            self.n_refined += 1

    def _map(self, keyframes: list[Keyframe]):
        desc = np.concatenate([k.desc for k in keyframes])
        pts = np.concatenate([k.pts_w for k in keyframes])
        return desc, pts

    def _locate(self, keyframes, uv, desc, K, T_guess, px):
        mdesc, mpts = self._map(keyframes)
        pairs = ratio_matches(desc, mdesc, self.cfg.ratio)
        if len(pairs) < self.cfg.min_inliers:
            return None, 0
        T, inl = pnp(mpts[pairs[:, 1]], uv[pairs[:, 0]], K, T_guess, px, self.cfg.seed)
        if T is None or len(inl) < self.cfg.min_inliers:
            return None, len(inl)
        return T, len(inl)

    # --- tracking -------------------------------------------------------------------------
    def track(self, frame: RGBDFrame) -> tuple[np.ndarray, bool]:
        cfg = self.cfg
        K = frame.intrinsics.matrix()
        px = cfg.reproj_px * frame.width / 320.0
        if self.orb is None or self.orb_width != frame.width:
            patch = max(11, round(cfg.patch_size * frame.width / 640))
            self.orb = cv2.ORB_create(nfeatures=cfg.n_features, fastThreshold=cfg.fast_threshold,
                                      edgeThreshold=patch, patchSize=patch)
            self.orb_width = frame.width
        uv, desc, pts_c = (features_with_depth(frame, self.orb, cfg) if frame_usable(frame)
                           else (np.zeros((0, 2)), np.zeros((0, 32), np.uint8), np.zeros((0, 3))))
        if not self.keyframes:
            if len(uv) < cfg.min_inliers:
                # Nothing to anchor the map on yet: identity, counted lost.
                T = self.motion.coast()
                return T, False
            T = np.eye(4) if self.motion.last is None else self.motion.predict()
            self._add_keyframe(frame, T, uv, desc, pts_c)
            self.motion.update(T)
            return T, True

        T_guess = self.motion.predict()
        T, n_inl = (None, 0)
        if len(uv) >= cfg.min_inliers:
            T, n_inl = self._locate(self.keyframes[-cfg.local_keyframes:], uv, desc, K, T_guess, px)
            if T is not None and relative_motion(T_guess, T)[0] > cfg.max_step_translation:
                T = None
            if T is None and len(self.keyframes) > cfg.local_keyframes:
                # Relocalise against older keyframes, one at a time (different viewpoints).
                older = self.keyframes[-cfg.reloc_keyframes:-cfg.local_keyframes][::-1]
                for kf in older:
                    T, n_inl = self._locate([kf], uv, desc, K, kf.T_wc, px)
                    if T is not None:
                        self.n_reloc += 1
                        break

        if T is None:
            self.n_lost_run += 1
            T = self.motion.coast()
            if self.n_lost_run >= cfg.reinit_after and len(uv) >= cfg.min_inliers:
                # Re-initialise: start a new keyframe at the prediction and go on from there.
                self._add_keyframe(frame, T, uv, desc, pts_c)
            return T, False

        self.n_lost_run = 0
        self.motion.update(T)
        if self.kf_inliers is None:
            self.kf_inliers = n_inl
        dt, dr = relative_motion(self.keyframes[-1].T_wc, T)
        if (n_inl < cfg.kf_inlier_ratio * self.kf_inliers or dt > cfg.kf_translation
                or dr > cfg.kf_rotation):
            self._add_keyframe(frame, T, uv, desc, pts_c)
            T = self.keyframes[-1].T_wc.copy()  # refined when the window refinement is on
            self.motion.last = T
        return T, True

    def stats(self) -> dict:
        return {"keyframes": len(self.keyframes), "relocalisations": self.n_reloc,
                "window_refinements": self.n_refined}
