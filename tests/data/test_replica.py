"""Replica (NICE-SLAM layout) loader on tiny fake scenes written with raw cv2."""

import json

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from neslam.data import ReplicaDataset
from neslam.errors import DataError
from neslam.geometry import preset

W, H = 40, 30
CAM = {"camera": {"w": W, "h": H, "fx": 35.0, "fy": 36.0, "cx": 19.5, "cy": 14.5,
                  "scale": 6553.5}}


def random_pose(rng):
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
    T[:3, 3] = rng.uniform(-2, 2, 3)
    return T


def make_replica(root, n=4, cam=CAM, size=(W, H), seed=0):
    rng = np.random.default_rng(seed)
    (root / "results").mkdir(parents=True)
    w, h = size
    poses, colors, depths = [], [], []
    for i in range(n):
        # smooth colour so JPEG keeps it close; depth is exact (PNG)
        c = np.full((h, w, 3), rng.integers(20, 235, 3), np.uint8)
        d = rng.integers(1, 60000, (h, w)).astype(np.uint16)
        cv2.imwrite(str(root / "results" / f"frame{i:06d}.jpg"), c[..., ::-1])
        cv2.imwrite(str(root / "results" / f"depth{i:06d}.png"), d)
        poses.append(random_pose(rng))
        colors.append(c)
        depths.append(d)
    np.savetxt(root / "traj.txt", np.stack(poses).reshape(n, 16))
    if cam is not None:
        (root / "cam_params.json").write_text(json.dumps(cam))
    return root, poses, colors, depths


def test_loads_frames_poses_and_timestamps(tmp_path):
    root, poses, colors, depths = make_replica(tmp_path / "room0")
    ds = ReplicaDataset(root)
    assert len(ds) == 4
    f = ds[3]
    assert (f.intrinsics.fx, f.intrinsics.cy, f.width, f.height) == (35.0, 14.5, W, H)
    np.testing.assert_allclose(f.color, colors[3] / 255.0, atol=3 / 255)
    np.testing.assert_allclose(f.depth, depths[3] / 6553.5, rtol=1e-6)
    np.testing.assert_allclose(f.pose, poses[3], atol=1e-12)
    assert f.timestamp == pytest.approx(3 / 30)
    np.testing.assert_allclose(ds.gt_poses(), np.stack(poses), atol=1e-12)


def test_stride_keeps_source_frame_time(tmp_path):
    root, poses, *_ = make_replica(tmp_path / "room0", n=5)
    ds = ReplicaDataset(root, stride=2, resolution=(20, 15))
    np.testing.assert_allclose(ds.timestamps(), np.array([0, 2, 4]) / 30)
    f = ds[1]
    assert f.index == 1 and f.depth.shape == (15, 20)
    np.testing.assert_allclose(f.pose, poses[2], atol=1e-12)
    assert f.intrinsics.fx == pytest.approx(17.5)


def test_cam_params_in_parent_and_preset_fallback(tmp_path):
    root, *_ = make_replica(tmp_path / "Replica" / "office0", cam=None)
    (tmp_path / "Replica" / "cam_params.json").write_text(json.dumps(CAM))
    assert ReplicaDataset(root).intrinsics.fx == 35.0
    root2, *_ = make_replica(tmp_path / "room1", n=1, cam=None, size=(1200, 680))
    ds = ReplicaDataset(root2)
    assert ds.intrinsics == preset("replica") and ds[0].depth.shape == (680, 1200)


def test_bad_traj_lines(tmp_path):
    root, *_ = make_replica(tmp_path / "a")
    lines = (root / "traj.txt").read_text().splitlines()
    lines[2] = " ".join(lines[2].split()[:15])
    (root / "traj.txt").write_text("\n".join(lines))
    with pytest.raises(DataError, match=r"traj.txt:3: expected 16"):
        ReplicaDataset(root)
    lines[2] = " ".join(["nan"] * 16)
    (root / "traj.txt").write_text("\n".join(lines))
    with pytest.raises(DataError, match=r"traj.txt:3: non-finite"):
        ReplicaDataset(root)
    (root / "traj.txt").write_text("\n".join(lines[:2]))
    with pytest.raises(DataError, match=r"2 poses but results/ has frame000003"):
        ReplicaDataset(root)


def test_missing_pieces(tmp_path):
    with pytest.raises(DataError, match="not found"):
        ReplicaDataset(tmp_path / "nope")
    root, *_ = make_replica(tmp_path / "a")
    (root / "results" / "depth000001.png").unlink()
    with pytest.raises(DataError, match="depth000001.png"):
        ReplicaDataset(root)
    root, *_ = make_replica(tmp_path / "b")
    (root / "traj.txt").unlink()
    with pytest.raises(DataError, match="traj.txt"):
        ReplicaDataset(root)
    (tmp_path / "c" / "results").mkdir(parents=True)
    with pytest.raises(DataError, match="no frame"):
        ReplicaDataset(tmp_path / "c")


def test_bad_cam_params_and_depth_size(tmp_path):
    root, *_ = make_replica(tmp_path / "a", cam={"camera": {"w": W, "h": H, "fx": 1.0}})
    with pytest.raises(DataError, match=r"cam_params.json.*missing field"):
        ReplicaDataset(root)
    root, *_ = make_replica(tmp_path / "b")
    bad = root / "results" / "depth000000.png"
    cv2.imwrite(str(bad), np.zeros((H, W - 1), np.uint16))
    with pytest.raises(DataError) as e:
        ReplicaDataset(root)[0]
    assert str(e.value).startswith(str(bad))
