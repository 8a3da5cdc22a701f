"""Frame-to-frame motion helpers shared by the odometry below SLAM and the classical trackers:
a constant-velocity model, pose distances and SO(3) repair of numpy ``(4, 4)`` poses, and the
checks and grey image a frame needs before OpenCV tracks it."""

from __future__ import annotations

import numpy as np
import torch

from neslam.data.frame import RGBDFrame
from neslam.geometry import orthonormalize as _orthonormalize
from neslam.geometry import pose_distance, pose_inverse, se3_exp, se3_log


def relative_motion(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation (deg) of ``T_a^-1 T_b`` for two ``(4, 4)`` numpy poses
    (:func:`neslam.geometry.pose_distance`)."""
    return pose_distance(torch.from_numpy(np.asarray(T_a)), torch.from_numpy(np.asarray(T_b)))


def orthonormalize(T: np.ndarray) -> np.ndarray:
    """Nearest rigid transform of a ``(4, 4)`` float64 matrix (see geometry.orthonormalize).

    OpenCV returns float32-accurate rotations; chained over hundreds of frames they drift
    out of SO(3) far enough for the trajectory writer to refuse them.
    """
    return _orthonormalize(torch.as_tensor(np.asarray(T, dtype=np.float64))).numpy()


class MotionModel:
    """Constant-velocity prediction from the last two tracked poses.

    The velocity is the last relative motion ``T_prev^-1 T_last``; after a loss it is damped
    in the tangent space, since a camera is more likely to have slowed down than to keep
    going at full speed.
    """

    def __init__(self, damping: float = 0.9):
        self.damping = damping
        self.last: np.ndarray | None = None
        self.step = np.eye(4)

    def update(self, T: np.ndarray) -> None:
        if self.last is not None:
            self.step = (pose_inverse(torch.from_numpy(self.last)) @ torch.from_numpy(T)).numpy()
        self.last = T.copy()

    def predict(self) -> np.ndarray:
        if self.last is None:
            return np.eye(4)
        return self.last @ self.step

    def coast(self) -> np.ndarray:
        """Predict and accept the prediction (a lost frame), damping the velocity."""
        T = self.predict()
        xi = se3_log(torch.from_numpy(self.step)[None]) * self.damping
        self.step = se3_exp(xi)[0].numpy()
        self.last = T
        return T


def frame_usable(frame: RGBDFrame, min_valid: float = 0.05) -> bool:
    """Whether a frame has enough valid depth and texture to be tracked at all."""
    depth_ok = np.count_nonzero(frame.depth > 0) >= min_valid * frame.depth.size
    return bool(depth_ok and float(np.std(frame.color)) > 1e-3)


def gray_u8(frame: RGBDFrame) -> np.ndarray:
    """``(H, W)`` uint8 grey image of a frame."""
    import cv2

    rgb = np.clip(frame.color * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
