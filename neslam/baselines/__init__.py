"""Classical baselines: ORB RGB-D odometry, OpenCV dense odometry, COLMAP SfM, TSDF fusion.

The dense odometry lives in :mod:`neslam.odometry` (SLAM's motion prior runs it too); it is
re-exported here as the baseline it also is.

Each tracker is ``track(frame) -> (T_wc, tracked)``; :func:`run_tracker` runs one over a
dataset into a :class:`TrackResult` (TUM trajectory + frames lost).
"""

from neslam.baselines.colmap import ColmapConfig, run_colmap
from neslam.baselines.common import TrackResult, run_tracker, save_result
from neslam.baselines.orb import ORBConfig, ORBOdometry
from neslam.baselines.tsdf import TSDFConfig, TSDFVolume, fuse_dataset, write_mesh_ply
from neslam.odometry import DenseOdometry, DenseOdometryConfig, MotionModel

__all__ = [
    "ColmapConfig", "DenseOdometry", "DenseOdometryConfig", "MotionModel", "ORBConfig",
    "ORBOdometry", "TSDFConfig", "TSDFVolume", "TrackResult", "fuse_dataset", "run_colmap",
    "run_tracker", "save_result", "write_mesh_ply",
]
