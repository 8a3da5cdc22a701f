"""ORB and dense odometry as baselines on a short synthetic sequence, and the lost-track path
(the dense odometry's own tests: tests/odometry)."""

import numpy as np
import pytest

from neslam.baselines.common import run_tracker, save_result
from neslam.baselines.orb import ORBConfig, ORBOdometry
from neslam.data.trajectory import read_tum_trajectory
from neslam.errors import ConfigError
from neslam.odometry import DenseOdometry, DenseOdometryConfig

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


def test_trajectory_written_and_readable(small_dataset, results, tmp_path):
    res = results["odometry"]
    path = save_result(res, tmp_path)
    stamps, poses = read_tum_trajectory(path)
    np.testing.assert_allclose(stamps, small_dataset.timestamps(), atol=1e-6)
    np.testing.assert_allclose(poses, res.poses, atol=1e-6)
    assert (tmp_path / "stats.json").is_file()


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
