"""Where tracking starts: the constant-velocity guess, or frame-to-frame RGB-D odometry.

Tracking against the neural map only converges from within a few degrees of the answer. On
hand-held real sequences (TUM fr1) the rotation changes faster than a constant-velocity model
follows, so the guess can be pushed into the basin by OpenCV's dense RGB-D odometry
(:mod:`neslam.odometry`) between the previous and the current frame. The map
then refines that guess; the odometry never decides a pose by itself.
"""

from __future__ import annotations

import time

import numpy as np
import torch

from neslam.data.frame import RGBDFrame
from neslam.geometry import orthonormalize
from neslam.slam.motion import is_jump


class OdometryPrior:
    """``guess(frame, cv_guess) -> (T_wc (4, 4), ok)``; ``remember(frame, pose)`` after tracking.

    The odometry result is only taken when it lies within the tracker's jump limits of the
    constant-velocity guess (a wrong odometry match would otherwise drag the pose away).
    """

    def __init__(self, max_translation: float, max_rotation_deg: float,
                 points: float = 0.07):
        from neslam.odometry import DenseOdometryConfig

        self.max_translation = max_translation
        self.max_rotation_deg = max_rotation_deg
        # points: share of the valid pixels the odometry uses (OpenCV's default 0.07)
        self.odom_cfg = DenseOdometryConfig(max_points_part=points)
        self.odom_cfg.validate()
        self.prev: tuple[RGBDFrame, np.ndarray] | None = None
        self.odom = None
        self.K = None
        self.failures: list[int] = []
        self.seconds = 0.0

    def __getstate__(self) -> dict:
        # the OpenCV odometry object does not pickle (checkpoints); it is remade on first use
        return {**self.__dict__, "odom": None, "K": None}

    def guess(self, frame: RGBDFrame, cv_guess: torch.Tensor,
              predict: bool = False) -> tuple[torch.Tensor, bool]:
        """``predict``: start the odometry from ``cv_guess`` (the previous frame is splatted
        into the predicted view), for motions too large for one step of it."""
        from neslam.odometry import make_odometry, relative_transform

        if self.prev is None:
            return cv_guess, False
        K = frame.intrinsics.matrix()
        if self.odom is None or not np.allclose(K, self.K):
            self.odom, self.K = make_odometry(self.odom_cfg, K), K
        prev_frame, prev_pose = self.prev
        t0 = time.perf_counter()
        start = None
        if predict:
            start = np.linalg.inv(cv_guess.detach().double().cpu().numpy()) @ prev_pose
        rel = relative_transform(self.odom, prev_frame, frame, start)  # prev -> this camera
        self.seconds += time.perf_counter() - t0
        if rel is None:
            self.failures.append(frame.index)
            return cv_guess, False
        T = orthonormalize(torch.from_numpy(prev_pose @ np.linalg.inv(rel)))
        T = T.to(cv_guess)
        if is_jump(cv_guess, T, self.max_translation, self.max_rotation_deg):
            self.failures.append(frame.index)
            return cv_guess, False
        return T, True

    def remember(self, frame: RGBDFrame, pose: torch.Tensor) -> None:
        self.prev = (frame, pose.detach().double().cpu().numpy())

    def move_frames(self, poses: dict) -> None:
        """New poses ``{frame index: (4, 4)}`` (bundle adjustment moved them)."""
        if self.prev is not None and self.prev[0].index in poses:
            self.prev = (self.prev[0], poses[self.prev[0].index].double().cpu().numpy())
