"""ORB and dense odometry on a short synthetic sequence, and the lost-track path."""

import numpy as np
import pytest
import torch

from neslam.baselines.common import run_tracker, save_result
from neslam.baselines.orb import ORBConfig, ORBOdometry
from neslam.data.trajectory import read_tum_trajectory
from neslam.errors import ConfigError
from neslam.geometry import se3_exp
from neslam.odometry import (
    DenseOdometry,
    DenseOdometryConfig,
    MotionModel,
    make_odometry,
    relative_transform,
)

from .conftest import FrameList, ate_cm, blank_frame, static_cm

# Bounds on 20 frames at 320x240 with default sensor noise (measured: ORB 1.4, odometry 0.6,
# keyframe odometry 0.25 cm); the camera moves ~18 cm and the static-camera ATE is ~5 cm.
ATE_BOUND_CM = {"orb": 2.5, "odometry": 1.5, "odometry_kf": 1.0}

TRACKERS = {
    "orb": lambda: ORBOdometry(ORBConfig()),
    "odometry": lambda: DenseOdometry(DenseOdometryConfig(mode="frame")),
    "odometry_kf": lambda: DenseOdometry(DenseOdometryConfig(mode="keyframe")),
}


def _gt_first_frame(poses, gt):
    """Express estimates in the GT world via the first frame (trackers start at identity)."""
    return gt[0] @ poses


@pytest.fixture(scope="module")
def results(small_dataset):
    return {name: run_tracker(make(), small_dataset, name, progress=False)
            for name, make in TRACKERS.items()}


@pytest.mark.parametrize("name", sorted(TRACKERS))
def test_tracks_synthetic_within_bound(name, small_dataset, results):
    res = results[name]
    gt = small_dataset.gt_poses()
    assert res.poses.shape == (len(small_dataset), 4, 4)
    assert res.frames_lost == 0
    err = ate_cm(gt, res.poses)
    assert err < ATE_BOUND_CM[name], f"{name} ATE {err:.2f} cm"
    assert err < 0.3 * static_cm(gt)
    # without alignment, from the first GT pose: the trackers start at identity
    drift = np.linalg.norm(_gt_first_frame(res.poses, gt)[:, :3, 3] - gt[:, :3, 3], axis=1)
    assert drift.max() < 0.05


@pytest.mark.parametrize("name", ["orb", "odometry"])
def test_blank_frame_is_lost_and_tracking_recovers(name, small_dataset):
    frames = [small_dataset[i] for i in range(len(small_dataset))]
    frames[10] = blank_frame(frames[10])
    res = run_tracker(TRACKERS[name](), FrameList(frames), name, progress=False)
    assert len(res.poses) == len(frames)
    assert np.isfinite(res.poses).all()
    assert res.lost[10] and res.frames_lost <= 3
    assert not res.lost[-1]
    gt = small_dataset.gt_poses()
    assert ate_cm(gt, res.poses) < 2 * ATE_BOUND_CM[name]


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


def test_trajectory_written_and_readable(small_dataset, results, tmp_path):
    res = results["odometry"]
    path = save_result(res, tmp_path)
    stamps, poses = read_tum_trajectory(path)
    np.testing.assert_allclose(stamps, small_dataset.timestamps(), atol=1e-6)
    np.testing.assert_allclose(poses, res.poses, atol=1e-6)
    assert (tmp_path / "stats.json").is_file()


def test_orthonormalize_repairs_drifted_rotation():
    from neslam.geometry import is_valid_pose
    from neslam.odometry.motion import orthonormalize

    T = se3_exp(torch.tensor([[0.1, 0.2, 0.3, 0.3, -0.2, 0.1]], dtype=torch.float64))[0].numpy()
    bad = T.copy()
    bad[:3, :3] *= 1.01  # a float32 chain's worth of scale drift, and more
    assert not bool(is_valid_pose(torch.from_numpy(bad)))
    fixed = orthonormalize(bad)
    assert bool(is_valid_pose(torch.from_numpy(fixed), atol=1e-9))
    np.testing.assert_allclose(fixed, T, atol=1e-9)


def test_motion_model_constant_velocity():
    step = se3_exp(torch.tensor([[0.01, 0.0, 0.02, 0.0, 0.03, 0.0]], dtype=torch.float64))[0]
    step = step.numpy()
    mm = MotionModel(damping=0.5)
    mm.update(np.eye(4))
    mm.update(step)
    np.testing.assert_allclose(mm.predict(), step @ step, atol=1e-12)
    coasted = mm.coast()
    np.testing.assert_allclose(coasted, step @ step, atol=1e-12)
    # damped: the next predicted step is half the motion
    half = se3_exp(torch.tensor([[0.005, 0.0, 0.01, 0.0, 0.015, 0.0]],
                                dtype=torch.float64))[0].numpy()
    np.testing.assert_allclose(mm.predict(), step @ step @ half, atol=1e-9)


@pytest.mark.parametrize("cls,kwargs,field", [
    (DenseOdometryConfig, {"type": "lidar"}, "odometry.type"),
    (DenseOdometryConfig, {"mode": "loop"}, "odometry.mode"),
    (ORBConfig, {"ratio": 1.5}, "orb.ratio"),
    (ORBConfig, {"min_inliers": 3}, "orb.min_inliers"),
])
def test_bad_config_names_field(cls, kwargs, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        cls(**kwargs).validate()


def test_orb_window_refinement_runs(small_dataset):
    res = run_tracker(ORBOdometry(ORBConfig(refine_window=4, kf_translation=0.03)),
                      FrameList([small_dataset[i] for i in range(14)]), "orb", progress=False)
    assert res.extra["window_refinements"] >= 1
    gt = small_dataset.gt_poses()[:14]
    assert ate_cm(gt, res.poses) < ATE_BOUND_CM["orb"]
