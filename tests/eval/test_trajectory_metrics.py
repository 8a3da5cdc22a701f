"""ATE / RPE / association / static-camera score against hand references."""

import numpy as np
import pytest
import torch
from evo.core.sync import matching_time_indices
from scipy.spatial.transform import Rotation

from neslam.data.trajectory import read_tum_trajectory
from neslam.errors import DataError, ShapeError
from neslam.eval.trajectory import (
    associate,
    ate,
    evaluate_trajectory,
    rpe,
    rpe_pairs,
    static_camera_ate,
)
from neslam.geometry import so3_exp


def random_traj(n=120, seed=0):
    rng = np.random.default_rng(seed)
    R = Rotation.random(n, random_state=seed).as_matrix()
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = np.cumsum(rng.normal(scale=0.05, size=(n, 3)), axis=0)
    return T


def world_transform(scale=1.0):
    R = so3_exp(torch.tensor([[0.4, 0.1, -0.7]], dtype=torch.float64))[0].numpy()
    return scale, R, np.array([1.0, -2.0, 0.5])


def moved(T, s, R, t):
    out = T.copy()
    out[:, :3, :3] = R @ T[:, :3, :3]
    out[:, :3, 3] = s * T[:, :3, 3] @ R.T + t
    return out


@pytest.mark.parametrize("sorted_", [True, False])
@pytest.mark.parametrize("n_ref,n_est", [(200, 80), (60, 150)])
def test_associate_matches_evo(sorted_, n_ref, n_est):
    rng = np.random.default_rng(n_ref + n_est)
    t_ref = np.sort(rng.uniform(0, 5, n_ref))
    t_est = np.sort(rng.uniform(-0.2, 5.2, n_est))
    if not sorted_:
        rng.shuffle(t_ref)
        rng.shuffle(t_est)
    i_ref, i_est = associate(t_ref, t_est, max_dt=0.01)
    # evo iterates over the shorter sequence and returns (short, long) indices.
    if n_est <= n_ref:
        e_est, e_ref = matching_time_indices(t_est, t_ref, 0.01)
    else:
        e_ref, e_est = matching_time_indices(t_ref, t_est, 0.01)
    assert len(i_ref) > 5
    np.testing.assert_array_equal(i_ref, e_ref)
    np.testing.assert_array_equal(i_est, e_est)
    assert np.all(np.abs(t_ref[i_ref] - t_est[i_est]) <= 0.01)


def test_associate_nearest_and_threshold():
    t_ref = np.array([0.0, 0.1, 0.2, 0.3])
    t_est = np.array([0.09, 0.215, 0.5])
    i, j = associate(t_ref, t_est, max_dt=0.02)
    assert i.tolist() == [1, 2] and j.tolist() == [0, 1]
    i, j = associate(t_ref, t_est, max_dt=0.005)
    assert len(i) == 0
    with pytest.raises(ShapeError):
        associate([0.0, np.nan], [0.0])


def test_ate_invariant_to_rigid_and_similarity():
    gt = random_traj()
    s, R, t = world_transform()
    assert ate(gt, moved(gt, s, R, t), align="se3")["rmse"] < 1e-9
    assert ate(gt, moved(gt, 1.0, R, t), align="none")["rmse"] > 0.1
    res = ate(gt, moved(gt, 0.5, R, t), align="sim3")
    assert res["rmse"] < 1e-9 and abs(res["scale"] - 2.0) < 1e-9
    assert ate(gt, moved(gt, 0.5, R, t), align="se3")["rmse"] > 0.01


def test_ate_statistics_hand_reference():
    gt = random_traj(50)
    err = np.random.default_rng(3).normal(size=(50, 3)) * 0.01
    est = gt.copy()
    est[:, :3, 3] += err
    d = np.sqrt((err**2).sum(1))
    res = ate(gt, est, align="none")
    ref = {"rmse": np.sqrt((d**2).mean()), "mean": d.mean(), "median": np.median(d),
           "max": d.max(), "min": d.min(), "std": d.std()}
    for k, v in ref.items():
        assert res[k] == pytest.approx(v, rel=1e-12)
    assert res["n"] == 50
    # positions-only input gives the same answer
    assert ate(gt[:, :3, 3], est[:, :3, 3], align="none")["rmse"] == pytest.approx(ref["rmse"])


def brute_rpe(gt, est, pairs):
    tr, rot = [], []
    for i, j in pairs:
        E = np.linalg.inv(np.linalg.inv(gt[i]) @ gt[j]) @ (np.linalg.inv(est[i]) @ est[j])
        tr.append(np.linalg.norm(E[:3, 3]))
        rot.append(np.degrees(Rotation.from_matrix(E[:3, :3]).magnitude()))
    return np.array(tr), np.array(rot)


@pytest.mark.parametrize("delta,all_pairs", [(1, False), (7, False), (7, True)])
def test_rpe_against_brute_force(delta, all_pairs):
    gt = random_traj(90)
    rng = np.random.default_rng(1)
    dR = so3_exp(torch.from_numpy(rng.normal(scale=0.02, size=(90, 3)))).numpy()
    est = gt.copy()
    est[:, :3, :3] = est[:, :3, :3] @ dR
    est[:, :3, 3] += rng.normal(scale=0.01, size=(90, 3))
    pairs = rpe_pairs(90, delta, all_pairs=all_pairs)
    if all_pairs:
        assert len(pairs) == 90 - delta
    else:
        assert pairs[:, 0].tolist() == list(range(0, 90 - delta, delta))
    tr, rot = brute_rpe(gt, est, pairs)
    res = rpe(gt, est, delta=delta, all_pairs=all_pairs)
    assert res["n"] == len(pairs)
    assert res["trans_rmse"] == pytest.approx(np.sqrt((tr**2).mean()), rel=1e-9)
    assert res["rot_rmse"] == pytest.approx(np.sqrt((rot**2).mean()), rel=1e-9)
    assert res["rot_max"] == pytest.approx(rot.max(), rel=1e-9)
    assert res["trans_median"] == pytest.approx(np.median(tr), rel=1e-9)


def test_rpe_invariant_to_world_frame_and_seconds_unit():
    gt = random_traj(61)
    _, R, t = world_transform()
    res = rpe(gt, moved(gt, 1.0, R, t))
    assert res["trans_rmse"] < 1e-9 and res["rot_rmse"] < 1e-6
    est = gt.copy()
    est[:, :3, 3] += np.random.default_rng(2).normal(scale=0.01, size=(61, 3))
    stamps = 10.0 + np.arange(61) / 30.0
    by_frames = rpe(gt, est, delta=30)
    by_seconds = rpe(gt, est, delta=1.0, unit="seconds", stamps=stamps)
    assert by_seconds["n"] == by_frames["n"] == 2
    assert by_seconds["trans_rmse"] == pytest.approx(by_frames["trans_rmse"], rel=1e-12)


def test_static_camera_ate_on_tum(tum_root):
    t, poses = read_tum_trajectory(tum_root / "groundtruth.txt")
    rgb = np.loadtxt(tum_root / "rgb.txt", usecols=0)
    span = (t >= rgb[0]) & (t <= rgb[-1])
    score = static_camera_ate(poses[span])
    assert score == pytest.approx(0.044, abs=0.002)
    # A camera that never moves scores exactly this under SE(3) alignment.
    est = np.tile(np.eye(4), (len(rgb), 1, 1))
    res = evaluate_trajectory(t, poses, rgb, est, max_dt=0.02)
    assert res["n_matched"] == len(rgb)
    assert res["ate"]["rmse"] == pytest.approx(res["static_ate"], rel=1e-9)
    assert res["static_ate"] == pytest.approx(score, abs=0.002)
    assert res["nothing_tracked"]
    good = evaluate_trajectory(t, poses, t[span], poses[span], max_dt=0.02)
    assert good["ate"]["rmse"] < 1e-9 and not good["nothing_tracked"]


def test_evaluate_trajectory_drops_missing_gt_and_rejects_bad_input():
    gt = random_traj(40)
    stamps = np.arange(40) / 30.0
    gt_nan = gt.copy()
    gt_nan[5] = np.nan
    res = evaluate_trajectory(stamps, gt_nan, stamps, gt)
    assert res["n_matched"] == 39 and res["ate"]["rmse"] < 1e-9
    assert res["rpe"]["trans_rmse"] < 1e-9
    est_nan = gt.copy()
    est_nan[3, 0, 3] = np.nan
    with pytest.raises(ShapeError, match="pose 3"):
        evaluate_trajectory(stamps, gt, stamps, est_nan)
    with pytest.raises(DataError, match="within"):
        evaluate_trajectory(stamps, gt, stamps + 100.0, gt)
    with pytest.raises(ShapeError):
        ate(gt, gt[:-1])
    with pytest.raises(ShapeError):
        rpe(gt[:, :3], gt[:, :3])
    with pytest.raises(ValueError):
        ate(gt, gt, align="affine")
