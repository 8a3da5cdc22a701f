"""Frame-to-frame RGB-D odometry (OpenCV's ``cv2.Odometry``) and motion helpers: below both the
SLAM system, whose motion prior it is, and the classical baselines, where it runs alone."""

from neslam.odometry.motion import MotionModel, frame_usable, gray_u8, relative_motion
from neslam.odometry.rgbd import (
    DenseOdometry,
    DenseOdometryConfig,
    make_odometry,
    relative_transform,
)

__all__ = ["DenseOdometry", "DenseOdometryConfig", "MotionModel", "frame_usable", "gray_u8",
           "make_odometry", "relative_motion", "relative_transform"]
