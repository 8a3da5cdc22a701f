"""neslam.odometry.rgbd: OpenCV's dense RGB-D odometry, its convention and the guided start."""

import numpy as np
import pytest
import torch

from neslam.baselines.common import run_tracker
from neslam.geometry import se3_exp
from neslam.odometry import DenseOdometry, DenseOdometryConfig, make_odometry, relative_transform
from tests.baselines.conftest import FrameList, ate_cm, static_cm


@pytest.mark.parametrize("kind", ["depth", "rgb"])
def test_icp_and_photometric_variants_track(kind, small_dataset):
    frames = FrameList([small_dataset[i] for i in range(10)])
    res = run_tracker(DenseOdometry(DenseOdometryConfig(type=kind)), frames, kind,
                      progress=False)
    gt = small_dataset.gt_poses()[:10]
    assert res.frames_lost == 0
    assert ate_cm(gt, res.poses) < 0.5 * static_cm(gt)


def test_opencv_odometry_convention(small_dataset):
    """cv2.Odometry's Rt maps source-camera points into the destination camera."""
    a, b = small_dataset[0], small_dataset[2]
    odom = make_odometry(DenseOdometryConfig(), a.intrinsics.matrix())
    rel = relative_transform(odom, a, b)
    gt = np.linalg.inv(b.pose) @ a.pose
    assert np.abs(rel[:3, 3] - gt[:3, 3]).max() < 0.005
    assert np.abs(rel[:3, :3] - gt[:3, :3]).max() < 0.005
    # and it is not the inverse (the motion is large enough to tell)
    assert np.abs(np.linalg.inv(gt)[:3, 3] - gt[:3, 3]).max() > 0.01


def test_guided_odometry_beyond_the_basin(small_dataset):
    """8 frames apart OpenCV alone fails; splatting to a rough guess first recovers it."""
    a, b = small_dataset[0], small_dataset[8]
    odom = make_odometry(DenseOdometryConfig(), a.intrinsics.matrix())
    gt = np.linalg.inv(b.pose) @ a.pose
    off = se3_exp(torch.tensor([[0.01, -0.01, 0.0, 0.0, 0.02, 0.0]], dtype=torch.float64))
    guess = off[0].numpy() @ gt  # 1.4 cm and 1.1 deg off
    rel = relative_transform(odom, a, b, guess)
    assert rel is not None
    assert np.abs(rel[:3, 3] - gt[:3, 3]).max() < 0.005
    unguided = relative_transform(odom, a, b)
    assert unguided is None or np.abs(unguided[:3, 3] - gt[:3, 3]).max() > 0.01
