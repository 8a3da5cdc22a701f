"""OpenCV dense RGB-D odometry (``cv2.Odometry``): photometric, ICP or both.

OpenCV 5.x API: ``cv2.Odometry(OdometryType, OdometrySettings, OdometryAlgoType)`` and
``compute(src_depth, src_rgb, dst_depth, dst_rgb) -> (ok, Rt)`` with ``Rt`` mapping source
camera points into the destination camera (checked against TUM ground truth). Frames are
matched either to the previous frame or to a keyframe that is replaced once the camera
has moved far enough from it; a failed match coasts on a constant-velocity model and is
counted lost. SLAM's motion prior (:mod:`neslam.slam.motion_prior`) and the dense-odometry
baseline (``neslam baseline odometry``) both run it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from neslam.data.frame import RGBDFrame
from neslam.errors import ConfigError
from neslam.geometry import splat_depth
from neslam.odometry.motion import (
    MotionModel,
    frame_usable,
    gray_u8,
    orthonormalize,
    relative_motion,
)

ODOMETRY_TYPES = {
    "rgbd": cv2.OdometryType_RGB_DEPTH,
    "depth": cv2.OdometryType_DEPTH,
    "rgb": cv2.OdometryType_RGB,
}
MODES = ("frame", "keyframe")


@dataclass
class DenseOdometryConfig:
    type: str = "rgbd"  # rgbd | depth (ICP) | rgb (photometric, depth of the source only)
    mode: str = "frame"  # frame-to-frame | frame-to-keyframe
    algo: str = "common"  # common | fast (OpenCV's own switch)
    kf_translation: float = 0.08  # m, keyframe mode
    kf_rotation: float = 8.0  # deg, keyframe mode
    max_translation: float = 0.15  # m per match; more is a failure
    max_rotation: float = 15.0  # deg per match
    min_depth: float = 0.1
    max_depth: float = 4.0
    reinit_after: int = 3  # consecutive failures before the reference is replaced
    # share of the valid pixels OpenCV uses (its default). The SLAM odometry prior sets 1.0
    # except on TUM: measured at neslam.slam.config.TrackingConfig.odometry_points
    max_points_part: float = 0.07

    def validate(self) -> None:
        if self.type not in ODOMETRY_TYPES:
            raise ConfigError("odometry.type", f"must be one of {sorted(ODOMETRY_TYPES)}, "
                              f"got '{self.type}'")
        if self.mode not in MODES:
            raise ConfigError("odometry.mode", f"must be one of {MODES}, got '{self.mode}'")
        if self.algo not in ("common", "fast"):
            raise ConfigError("odometry.algo", f"must be 'common' or 'fast', got '{self.algo}'")
        if not 0 < self.max_points_part <= 1:
            raise ConfigError("odometry.max_points_part",
                              f"must be in (0, 1], got {self.max_points_part!r}")
        if not 0 <= self.min_depth < self.max_depth:
            raise ConfigError("odometry.max_depth", "need 0 <= min_depth < max_depth")


def make_odometry(cfg: DenseOdometryConfig, K: np.ndarray):
    settings = cv2.OdometrySettings()
    settings.setCameraMatrix(np.asarray(K, dtype=np.float32))
    settings.setMinDepth(cfg.min_depth)
    settings.setMaxDepth(cfg.max_depth)
    settings.setMaxTranslation(cfg.max_translation)
    settings.setMaxRotation(cfg.max_rotation)
    settings.setMaxPointsPart(cfg.max_points_part)
    algo = cv2.OdometryAlgoType_FAST if cfg.algo == "fast" else cv2.OdometryAlgoType_COMMON
    return cv2.Odometry(ODOMETRY_TYPES[cfg.type], settings, algo)


def splat_to_view(frame: RGBDFrame, T_dst_src: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forward-warp a frame's depth and grey image into a nearby view (z-buffered splat).

    ``(depth (H, W) float32, grey (H, W) uint8)``; pixels nothing lands on get depth 0.
    """
    depth = torch.from_numpy(np.ascontiguousarray(frame.depth, dtype=np.float32))[None, None]
    out_d, idx = splat_depth(depth, torch.from_numpy(np.asarray(T_dst_src)).float(),
                             frame.intrinsics.matrix_tensor(), return_index=True)
    idx = idx[0, 0].numpy()
    gray = gray_u8(frame).reshape(-1)
    out_g = np.where(idx >= 0, gray[np.maximum(idx, 0)], 0).astype(np.uint8)
    return out_d[0, 0].numpy(), out_g


def relative_transform(odom, src: RGBDFrame, dst: RGBDFrame, T_guess: np.ndarray | None = None,
                       depth_only: bool = False) -> np.ndarray | None:
    """``T_dst_src`` (source camera -> destination camera) or None on failure.

    OpenCV's ``compute`` takes no initial guess and only converges within a few degrees,
    so with ``T_guess`` (a predicted ``T_dst_src``) the source is first splatted into the
    predicted view and only the small remaining motion is estimated.
    """
    src_d, src_g = src.depth, gray_u8(src)
    if T_guess is not None:
        src_d, src_g = splat_to_view(src, T_guess)
    try:
        if depth_only:  # OpenCV's ICP refuses the four-image overload
            ok, Rt = odom.compute(src_d, dst.depth)
        else:
            ok, Rt = odom.compute(src_d, src_g, dst.depth, gray_u8(dst))
    except cv2.error:
        return None
    if not ok or Rt is None or not np.isfinite(Rt).all():
        return None
    Rt = np.asarray(Rt, dtype=np.float64)
    return Rt if T_guess is None else Rt @ T_guess


class DenseOdometry:
    """``track(frame) -> (T_wc (4, 4), tracked: bool)`` with ``cv2.Odometry``."""

    def __init__(self, cfg: DenseOdometryConfig | None = None):
        self.cfg = cfg or DenseOdometryConfig()
        self.cfg.validate()
        self.odom = None
        self.K = None
        self.ref: RGBDFrame | None = None
        self.ref_pose: np.ndarray | None = None
        self.prev: tuple[RGBDFrame, np.ndarray] | None = None  # last tracked frame and pose
        self.motion = MotionModel()
        self.n_fail_run = 0
        self.n_keyframes = 0

    def _set_ref(self, frame: RGBDFrame, T: np.ndarray) -> None:
        self.ref, self.ref_pose = frame, T.copy()
        self.n_keyframes += 1

    def prev_frame(self) -> RGBDFrame | None:
        return None if self.prev is None else self.prev[0]

    def _match(self, ref: RGBDFrame, ref_pose: np.ndarray, frame: RGBDFrame) -> np.ndarray | None:
        guess = None
        if ref is not self.prev_frame():
            # far from the reference: start from the constant-velocity prediction
            guess = np.linalg.inv(self.motion.predict()) @ ref_pose
        rel = relative_transform(self.odom, ref, frame, guess,
                                 depth_only=self.cfg.type == "depth")
        if rel is None:
            return None
        T = orthonormalize(ref_pose @ np.linalg.inv(orthonormalize(rel)))
        dt, dr = relative_motion(self.motion.predict(), T)
        if dt > self.cfg.max_translation or dr > self.cfg.max_rotation:
            return None  # a jump the motion so far does not explain
        return T

    def track(self, frame: RGBDFrame) -> tuple[np.ndarray, bool]:
        K = frame.intrinsics.matrix()
        if self.odom is None or not np.allclose(K, self.K):
            self.odom, self.K = make_odometry(self.cfg, K), K
        usable = frame_usable(frame)
        if self.ref is None:
            T = self.motion.coast() if self.motion.last is not None else np.eye(4)
            if not usable:
                self.motion.last = T
                return T, False
            self._set_ref(frame, T)
            self.motion.update(T)
            return T, True

        T = self._match(self.ref, self.ref_pose, frame) if usable else None
        if T is None and usable and self.prev is not None and self.prev[0] is not self.ref:
            # The keyframe is too far away: fall back to the previous frame and re-key.
            T = self._match(*self.prev, frame)
            if T is not None:
                self._set_ref(frame, T)
        if T is None:
            self.n_fail_run += 1
            T = self.motion.coast()
            if usable and self.n_fail_run >= self.cfg.reinit_after:
                self._set_ref(frame, T)
            return T, False

        self.n_fail_run = 0
        self.motion.update(T)
        self.prev = (frame, T)
        if self.cfg.mode == "frame":
            self._set_ref(frame, T)
        else:
            dt, dr = relative_motion(self.ref_pose, T)
            if dt > self.cfg.kf_translation or dr > self.cfg.kf_rotation:
                self._set_ref(frame, T)
        return T, True

    def stats(self) -> dict:
        return {"keyframes": self.n_keyframes if self.cfg.mode == "keyframe" else None}
