"""ScanNet (SensReader export) loader on tiny fake scenes written with raw cv2."""

import cv2
import numpy as np
import pytest

from neslam.data import ScanNetDataset
from neslam.errors import DataError
from neslam.geometry import preset

CW, CH = 52, 39  # colour bigger than depth, as in ScanNet (1296x968 vs 640x480)
DW, DH = 24, 18
K_DEPTH = np.array([[21.0, 0, 11.7, 0], [0, 21.5, 8.9, 0], [0, 0, 1, 0], [0, 0, 0, 1]])


def make_scannet(root, n=4, k_depth=K_DEPTH, invalid=(2,), seed=0):
    rng = np.random.default_rng(seed)
    for sub in ("color", "depth", "pose", "intrinsic"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    poses, depths, colors = [], [], []
    for i in range(n):
        c = np.full((CH, CW, 3), rng.integers(20, 235, 3), np.uint8)
        d = rng.integers(0, 8000, (DH, DW)).astype(np.uint16)
        T = np.eye(4)
        T[:3, 3] = rng.uniform(-1, 1, 3)
        if i in invalid:
            T[:] = -np.inf
        cv2.imwrite(str(root / "color" / f"{i}.jpg"), c[..., ::-1])
        cv2.imwrite(str(root / "depth" / f"{i}.png"), d)
        np.savetxt(root / "pose" / f"{i}.txt", T)
        poses.append(T)
        depths.append(d)
        colors.append(c)
    if k_depth is not None:
        np.savetxt(root / "intrinsic" / "intrinsic_depth.txt", k_depth)
    return root, poses, colors, depths


def test_frames_resized_to_depth_with_depth_intrinsics(tmp_path):
    root, poses, colors, depths = make_scannet(tmp_path / "scene0000_00", n=12)
    ds = ScanNetDataset(root)
    assert len(ds) == 12
    # numeric order, not lexicographic ("10" after "9")
    np.testing.assert_allclose(ds.timestamps(), np.arange(12) / 30)
    f = ds[10]
    assert f.color.shape == (DH, DW, 3) and f.depth.shape == (DH, DW)
    k = f.intrinsics
    assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height) == (21.0, 21.5, 11.7, 8.9, DW, DH)
    np.testing.assert_allclose(f.depth, depths[10] / 1000.0, rtol=1e-6)
    np.testing.assert_allclose(f.color, colors[10][:DH, :DW] / 255.0, atol=3 / 255)  # uniform
    np.testing.assert_allclose(f.pose, poses[10])


def test_invalid_poses_are_none(tmp_path):
    root, *_ = make_scannet(tmp_path / "s", invalid=(0, 2))
    ds = ScanNetDataset(root)
    assert ds[0].pose is None and ds[2].pose is None and ds[1].pose is not None
    gt = ds.gt_poses()
    assert np.isnan(gt[[0, 2]]).all() and np.isfinite(gt[[1, 3]]).all()


def test_intrinsics_3x3_colour_and_preset_fallbacks(tmp_path):
    root, *_ = make_scannet(tmp_path / "a", k_depth=K_DEPTH[:3, :3])
    assert ScanNetDataset(root).intrinsics.fy == 21.5

    root, *_ = make_scannet(tmp_path / "b", k_depth=None)
    k_color = np.array([[50.0, 0, 25.5], [0, 50.0, 19.0], [0, 0, 1]])
    np.savetxt(root / "intrinsic" / "intrinsic_color.txt", k_color)
    k = ScanNetDataset(root).intrinsics
    sx = DW / CW
    assert k.fx == pytest.approx(50.0 * sx) and k.cx == pytest.approx((25.5 + 0.5) * sx - 0.5)

    root, *_ = make_scannet(tmp_path / "c", k_depth=None)
    assert ScanNetDataset(root).intrinsics == preset("scannet").resize(DW, DH)


def test_frames_subfolder_and_resolution(tmp_path):
    root, *_ = make_scannet(tmp_path / "scene" / "frames")
    ds = ScanNetDataset(tmp_path / "scene", resolution=(12, 9), max_frames=2)
    assert len(ds) == 2 and ds[1].color.shape == (9, 12, 3)
    assert ds.intrinsics.fx == pytest.approx(10.5)


def test_bad_files(tmp_path):
    root, *_ = make_scannet(tmp_path / "a")
    (root / "pose" / "1.txt").write_text("1 0 0 0\n0 1 0\n0 0 1 0\n0 0 0 1\n")
    with pytest.raises(DataError, match=r"1.txt:2: expected 4 values"):
        ScanNetDataset(root)
    (root / "pose" / "1.txt").unlink()
    with pytest.raises(DataError, match=r"pose for 1.jpg not found"):
        ScanNetDataset(root)

    root, *_ = make_scannet(tmp_path / "b")
    (root / "depth" / "3.png").unlink()
    with pytest.raises(DataError, match="depth image for 3.jpg"):
        ScanNetDataset(root)

    root, *_ = make_scannet(tmp_path / "c")
    bad = root / "depth" / "1.png"
    cv2.imwrite(str(bad), np.zeros((DH, DW), np.uint8))
    ds = ScanNetDataset(root)
    with pytest.raises(DataError, match="16-bit") as e:
        ds[1]
    assert str(bad) in str(e.value)
    cv2.imwrite(str(bad), np.zeros((DH + 2, DW), np.uint16))
    with pytest.raises(DataError, match="first one is 24x18") as e:
        ds[1]
    assert str(e.value).startswith(str(bad))

    with pytest.raises(DataError, match="not found"):
        ScanNetDataset(tmp_path / "nope")
