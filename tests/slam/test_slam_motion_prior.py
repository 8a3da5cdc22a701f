"""OdometryPrior: where tracking starts with tracking.motion_prior=odometry."""

import numpy as np
import pytest
import torch

from neslam.data.detect import open_dataset
from neslam.errors import ConfigError
from neslam.geometry import pose_distance, pose_inverse, se3_exp, se3_log
from neslam.slam.config import SLAMConfig
from neslam.slam.motion_prior import OdometryPrior


@pytest.fixture(scope="module")
def tum_pair():
    from tests.conftest import tum_rpy_root

    root = tum_rpy_root()
    if not (root / "rgb.txt").is_file():
        pytest.skip(f"TUM fr1/rpy sample not found at {root}")
    ds = open_dataset(root, resolution=(320, 240))
    gt = ds.gt_poses()
    # frames 3 apart in the fast-rotating part: the static guess is off by degrees
    i, j = 60, 63
    return ds[i], ds[j], torch.from_numpy(gt[i]), torch.from_numpy(gt[j])


def test_odometry_guess_is_closer_to_ground_truth_than_the_static_guess(tum_pair):
    prev, cur, T_prev, T_cur = tum_pair
    prior = OdometryPrior(max_translation=0.15, max_rotation_deg=15.0)
    prior.remember(prev, T_prev)
    guess, ok = prior.guess(cur, T_prev.clone())
    assert ok and prior.failures == []
    dt0, dr0 = pose_distance(T_cur, T_prev)
    dt, dr = pose_distance(T_cur, guess)
    assert dr0 > 1.5  # the pair really moves
    assert dr < 0.35 * dr0 and dr < 1.0
    assert dt < 0.02
    assert torch.allclose(guess[:3, :3] @ guess[:3, :3].T, torch.eye(4, dtype=guess.dtype)[:3, :3],
                          atol=1e-6)


def test_odometry_guess_outside_the_jump_limits_keeps_the_velocity_guess(tum_pair):
    prev, cur, T_prev, _ = tum_pair
    prior = OdometryPrior(max_translation=1e-4, max_rotation_deg=1e-3)
    prior.remember(prev, T_prev)
    cv_guess = T_prev.clone()
    guess, ok = prior.guess(cur, cv_guess)
    assert not ok and prior.failures == [cur.index]
    assert torch.equal(guess, cv_guess)


def test_first_frame_has_no_odometry(tum_pair):
    _, cur, T_prev, _ = tum_pair
    prior = OdometryPrior(0.15, 15.0)
    guess, ok = prior.guess(cur, T_prev)
    assert not ok and torch.equal(guess, T_prev) and prior.failures == []


def test_motion_prior_config_value_is_checked():
    cfg = SLAMConfig()
    cfg.tracking.motion_prior = "imu"
    with pytest.raises(ConfigError, match="tracking.motion_prior"):
        cfg.validate()


def test_textureless_flat_frame_falls_back(tum_pair):
    prev, cur, T_prev, _ = tum_pair
    import dataclasses

    blank = dataclasses.replace(cur, color=np.zeros_like(cur.color),
                                depth=np.zeros_like(cur.depth))
    prior = OdometryPrior(0.15, 15.0)
    prior.remember(prev, T_prev)
    guess, ok = prior.guess(blank, T_prev)
    assert not ok and torch.equal(guess, T_prev) and prior.failures == [cur.index]


def test_odometry_on_all_pixels_is_closer_to_the_truth_than_on_opencvs_sample(tmp_path):
    # OpenCV's default uses 7 % of the valid pixels; on 320x240 synthetic rooms all of them
    # cut the frame-to-frame translation error about 1.5-3x (measured over 20 pairs each)
    from neslam.data import open_dataset
    from neslam.data.synth import generate

    root = generate(tmp_path / "room", n_frames=7, width=320, height=240, seed=0,
                    noise="default", photo_dir=None, progress=False)
    ds = open_dataset(root)
    gt = ds.gt_poses()
    err = {}
    for points in (0.07, 1.0):
        e = []
        for i in range(1, len(ds)):
            prior = OdometryPrior(0.15, 15.0, points)
            prior.remember(ds[i - 1], torch.from_numpy(gt[i - 1]))
            guess, ok = prior.guess(ds[i], torch.from_numpy(gt[i - 1]))
            assert ok
            e.append(pose_distance(torch.from_numpy(gt[i]), guess)[0])
        err[points] = float(np.mean(e))
    assert err[1.0] < 0.7 * err[0.07]


def test_odometry_prior_refuses_a_point_share_outside_0_1_when_built():
    with pytest.raises(ConfigError, match="max_points_part"):
        OdometryPrior(0.15, 15.0, points=0.0)


def test_a_predicted_start_takes_motions_too_large_for_one_odometry_step():
    from tests.conftest import tum_rpy_root

    root = tum_rpy_root()
    if not (root / "rgb.txt").is_file():
        pytest.skip(f"TUM fr1/rpy sample not found at {root}")
    ds = open_dataset(root, resolution=(320, 240))
    gt = ds.gt_poses()
    i, j = 60, 64  # four frames of fast rotation: 8.6 degrees apart
    T_prev, T_cur = torch.from_numpy(gt[i]), torch.from_numpy(gt[j])
    # a prediction a fifth of the motion off, as a constant-velocity guess would be
    start = T_prev @ se3_exp(0.8 * se3_log((pose_inverse(T_prev) @ T_cur)[None]))[0]
    res = {}
    for predict in (False, True):
        prior = OdometryPrior(0.15, 15.0)
        prior.remember(ds[i], T_prev)
        guess, ok = prior.guess(ds[j], start, predict=predict)
        res[predict] = (ok, pose_distance(T_cur, guess)[1])
    assert pose_distance(T_cur, T_prev)[1] > 6.0
    assert res[True][0] and res[True][1] < 1.0
    assert not res[False][0] or res[False][1] > 2 * res[True][1]


def test_odometry_reads_the_depth_prior_when_asked(tum_pair):
    from types import SimpleNamespace

    from neslam.slam.frontend import TrackingFrontEnd

    prev, cur, *_ = tum_pair
    D = torch.from_numpy(cur.depth.copy()) * 0.5 + 0.25  # stands for the net's D
    kf = SimpleNamespace(depth=D)
    for kind, want in (("sensor", cur.depth), ("prior", D.numpy())):
        cfg = SLAMConfig()
        cfg.tracking.motion_prior = "odometry"  # without an odometry prior nothing reads it
        cfg.tracking.odometry_depth = kind
        front = TrackingFrontEnd.from_config(cfg, "cpu", pixel_selector=None)
        got = front.odometry_frame(cur, kf)
        assert np.array_equal(got.depth, want)
        assert got.index == cur.index and np.array_equal(got.color, cur.color)
    assert cur.depth.max() > 0 and not np.array_equal(cur.depth, D.numpy())  # not edited
