"""TUM loader on tiny fake folders and on the shared fr1/rpy sample.

References used: a literal re-implementation of the benchmark's ``associate.py``, scipy's
Slerp for ground-truth interpolation, an analytic trajectory, and ``cv2.undistortPoints``
for the direction of undistortion.
"""

import json
import random

import cv2
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation, Slerp

from neslam.data import TUMDataset
from neslam.data.tum import associate, interpolate_poses, read_file_list
from neslam.errors import DataError
from neslam.geometry import is_valid_pose

W, H = 32, 24
FAKE_K = dict(fx=30.0, fy=31.0, cx=15.5, cy=11.5, width=W, height=H)
OMEGA = 0.8  # rad/s about world z, for the analytic trajectory


def analytic_pose(t):
    R = Rotation.from_euler("z", OMEGA * t) * Rotation.from_euler("xy", [0.3, -0.2])
    T = np.eye(4)
    T[:3, :3] = R.as_matrix()
    T[:3, 3] = [1.0 + 0.1 * t, -0.2 * t, 0.5 + 0.05 * t]
    return T


def write_list(path, stamps, folder, header="# timestamp filename\n"):
    path.write_text(header + "".join(f"{t:.6f} {folder}/{t:.6f}.png\n" for t in stamps))


def make_tum(root, rgb_t=None, depth_t=None, gt_t="auto", intr=FAKE_K, seed=0, clean=False):
    """A tiny TUM folder written with raw cv2; returns (root, colour uint8 list, depth raw)."""
    rng = np.random.default_rng(seed)
    rgb_t = np.arange(5) / 30.0 + 100.0 if rgb_t is None else np.asarray(rgb_t)
    depth_t = rgb_t + 0.003 if depth_t is None else np.asarray(depth_t)
    for sub in ("rgb", "depth") + (("depth_clean",) if clean else ()):
        (root / sub).mkdir(parents=True, exist_ok=True)
    colors, depths = [], []
    for t in rgb_t:
        c = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
        cv2.imwrite(str(root / "rgb" / f"{t:.6f}.png"), c[..., ::-1])
        colors.append(c)
    for t in depth_t:
        d = rng.integers(0, 20000, (H, W)).astype(np.uint16)
        cv2.imwrite(str(root / "depth" / f"{t:.6f}.png"), d)
        if clean:
            cv2.imwrite(str(root / "depth_clean" / f"{t:.6f}.png"), d // 2)
        depths.append(d)
    write_list(root / "rgb.txt", rgb_t, "rgb", "# color images\n# timestamp filename\n")
    write_list(root / "depth.txt", depth_t, "depth")
    if clean:
        write_list(root / "depth_clean.txt", depth_t, "depth_clean")
    if intr is not None:
        (root / "intrinsics.json").write_text(json.dumps(intr))
    if gt_t is not None:
        if isinstance(gt_t, str):
            gt_t = np.arange(rgb_t.min() - 0.1, rgb_t.max() + 0.1, 0.01)
        lines = ["# timestamp tx ty tz qx qy qz qw"]
        for t in gt_t:
            T = analytic_pose(t)
            q = Rotation.from_matrix(T[:3, :3]).as_quat()
            lines.append(f"{t:.6f} " + " ".join(f"{v:.12f}" for v in [*T[:3, 3], *q]))
        (root / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    return root, colors, depths


def reference_associate(first, second, offset=0.0, max_difference=0.02):
    """associate.py of the TUM benchmark, verbatim in logic (dict keys = stamps)."""
    first_keys, second_keys = list(first), list(second)
    potential = [(abs(a - (b + offset)), a, b) for a in first_keys for b in second_keys
                 if abs(a - (b + offset)) < max_difference]
    potential.sort()
    matches = []
    for _diff, a, b in potential:
        if a in first_keys and b in second_keys:
            first_keys.remove(a)
            second_keys.remove(b)
            matches.append((a, b))
    matches.sort()
    return matches


# --- pure functions ------------------------------------------------------------------------
def test_associate_greedy_by_difference():
    # 100.015 is nearer to 100.010 than 100.000 is, so it wins despite coming later
    ia, ib = associate(np.array([100.0, 100.015]), np.array([100.010]))
    assert ia.tolist() == [1] and ib.tolist() == [0]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_associate_matches_reference_on_jittered_stamps(seed):
    rnd = random.Random(seed)
    a = sorted({round(i / 30 + rnd.uniform(-0.012, 0.012), 6) for i in range(150)
                if rnd.random() > 0.1})
    b = sorted({round(i / 30 + rnd.uniform(-0.02, 0.02), 6) for i in range(160)
                if rnd.random() > 0.1})
    for offset in (0.0, 0.011):
        ia, ib = associate(np.array(a), np.array(b), offset=offset)
        got = [(a[i], b[j]) for i, j in zip(ia, ib)]
        assert got == reference_associate(a, b, offset=offset)
        assert len(got) > 50
    assert [len(x) for x in associate(np.array([]), np.array(b))] == [0, 0]


def test_interpolation_matches_analytic_motion_and_rule():
    gt_t = np.arange(0.0, 1.0, 0.01)
    gt = np.stack([analytic_pose(t) for t in gt_t])
    gt_t = np.delete(gt_t, np.s_[50:55])  # a 0.06 s mocap dropout between 0.49 and 0.55
    gt = np.delete(gt, np.s_[50:55], axis=0)
    q = np.array([0.123, 0.5, 0.3, -0.01, 0.995, 1.5, 0.2])
    out = interpolate_poses(gt_t, gt, q, max_gap=0.02)
    valid = np.isfinite(out).all(axis=(1, 2))
    # 0.5 sits in the dropout, -0.01 / 0.995 / 1.5 lie outside the samples (0.995 is
    # 0.005 after the last one but nothing follows it)
    assert valid.tolist() == [True, False, True, False, False, False, True]
    for k in np.flatnonzero(valid):
        np.testing.assert_allclose(out[k], analytic_pose(q[k]), atol=1e-9)


def test_read_file_list_errors(tmp_path):
    p = tmp_path / "rgb.txt"
    p.write_text("# c\n1.0 rgb/a.png\n\n2.0\n")
    with pytest.raises(DataError, match=r"rgb.txt:4"):
        read_file_list(p)
    p.write_text("# c\nabc rgb/a.png\n")
    with pytest.raises(DataError, match=r"rgb.txt:2.*non-numeric"):
        read_file_list(p)
    p.write_text("1.0 a.png\n1.0 b.png\n")
    with pytest.raises(DataError, match=r"rgb.txt:2.*repeats line 1"):
        read_file_list(p)


# --- fake folders --------------------------------------------------------------------------
def test_fake_sequence_loads_exactly(tmp_path):
    root, colors, depths = make_tum(tmp_path / "seq", clean=True)
    ds = TUMDataset(root)
    assert len(ds) == 5 and ds.camera == "intrinsics.json"
    f = ds[2]
    assert f.color.dtype == np.float32 and f.depth.dtype == np.float32
    np.testing.assert_allclose(f.color, colors[2] / 255.0, atol=1e-7)
    np.testing.assert_allclose(f.depth, depths[2] / 5000.0, rtol=1e-6)
    np.testing.assert_allclose(f.depth_clean, (depths[2] // 2) / 5000.0, rtol=1e-6)
    assert f.timestamp == pytest.approx(100.0 + 2 / 30) and f.index == 2
    np.testing.assert_allclose(f.pose, analytic_pose(f.timestamp), atol=1e-6)
    np.testing.assert_allclose(ds.timestamps(), 100.0 + np.arange(5) / 30, atol=1e-6)
    assert ds.summary()["gt_coverage"] == 1.0


def test_fake_resize_stride_and_max_frames(tmp_path):
    root, *_ = make_tum(tmp_path / "seq", rgb_t=100.0 + np.arange(9) / 30)
    ds = TUMDataset(root, resolution=(16, 12), stride=2, max_frames=3)
    assert len(ds) == 3
    np.testing.assert_allclose(ds.timestamps(), 100.0 + np.array([0, 2, 4]) / 30, atol=1e-6)
    f = ds[1]
    assert f.color.shape == (12, 16, 3) and f.depth.shape == (12, 16)
    assert f.intrinsics == ds.intrinsics
    assert (ds.intrinsics.fx, ds.intrinsics.cx) == (15.0, (15.5 + 0.5) / 2 - 0.5)


def test_frames_without_gt_are_none(tmp_path):
    rgb_t = 100.0 + np.arange(6) / 30
    gt_t = np.arange(100.0 + 0.05, 100.3, 0.01)  # starts after the first two frames
    root, *_ = make_tum(tmp_path / "seq", rgb_t=rgb_t, gt_t=gt_t)
    ds = TUMDataset(root)
    has = [ds[i].pose is not None for i in range(len(ds))]
    assert has == [False, False, True, True, True, True]
    assert np.isnan(ds.gt_poses()[:2]).all() and np.isfinite(ds.gt_poses()[2:]).all()
    assert ds.summary()["gt_coverage"] == pytest.approx(4 / 6)


def test_no_groundtruth_file_gives_no_poses(tmp_path):
    root, *_ = make_tum(tmp_path / "seq", gt_t=None)
    ds = TUMDataset(root)
    assert ds[0].pose is None and np.isnan(ds.gt_poses()).all()


@pytest.mark.parametrize("name,camera", [("rgbd_dataset_freiburg2_desk", "tum_fr2"),
                                         ("tum_fr3_office", "tum_fr3"), ("my_seq", "tum_fr1")])
def test_preset_from_folder_name(tmp_path, name, camera):
    root = tmp_path / name
    root.mkdir()
    write_list(root / "rgb.txt", [1.0], "rgb")
    write_list(root / "depth.txt", [1.0], "depth")
    for sub in ("rgb", "depth"):
        (root / sub).mkdir()
    cv2.imwrite(str(root / "rgb" / "1.000000.png"), np.zeros((480, 640, 3), np.uint8))
    cv2.imwrite(str(root / "depth" / "1.000000.png"), np.zeros((480, 640), np.uint16))
    ds = TUMDataset(root)
    assert ds.camera == camera and ds[0].color.shape == (480, 640, 3)


def test_undistortion_moves_a_dot_where_opencv_says(tmp_path):
    w, h = 640, 480
    dist = [0.2624, -0.9531, -0.0054, 0.0026, 1.1633]  # the fr1 camera
    intr = dict(fx=517.3, fy=516.5, cx=318.6, cy=255.3, width=w, height=h, dist=dist)
    root, *_ = make_tum(tmp_path / "seq", rgb_t=[1.0], intr=intr, gt_t=None)
    p_dist = np.array([40.0, 30.0])  # near a corner, where distortion is largest
    color = np.zeros((h, w, 3), np.uint8)
    cv2.circle(color, tuple(int(v) for v in p_dist), 2, (255, 255, 255), -1)
    cv2.imwrite(str(root / "rgb" / "1.000000.png"), color)
    depth = np.zeros((h, w), np.uint16)
    cv2.circle(depth, tuple(int(v) for v in p_dist), 2, 5000, -1)
    cv2.imwrite(str(root / "depth" / "1.003000.png"), depth)

    f = TUMDataset(root)[0]
    K = np.array([[intr["fx"], 0, intr["cx"]], [0, intr["fy"], intr["cy"]], [0, 0, 1]])
    p_ref = cv2.undistortPoints(p_dist[None, None], K, np.array(dist), P=K)[0, 0]
    assert np.linalg.norm(p_ref - p_dist) > 3  # the check below can tell the two apart

    def centroid(mask_weight):
        v, u = np.nonzero(mask_weight > 0)
        wts = mask_weight[v, u]
        return np.array([(u * wts).sum(), (v * wts).sum()]) / wts.sum()

    np.testing.assert_allclose(centroid(f.color[..., 0]), p_ref, atol=0.5)
    np.testing.assert_allclose(centroid(f.depth), p_ref, atol=1.0)
    assert set(np.unique(f.depth)) <= {0.0, 1.0}  # nearest: no blended depths
    assert f.intrinsics.dist == ()


# --- bad input -----------------------------------------------------------------------------
def test_missing_folder_and_rgb_txt(tmp_path):
    with pytest.raises(DataError, match="not found"):
        TUMDataset(tmp_path / "nope")
    root, *_ = make_tum(tmp_path / "seq")
    (root / "rgb.txt").unlink()
    with pytest.raises(DataError, match="rgb.txt"):
        TUMDataset(root)


def test_missing_image_named_with_list_line(tmp_path):
    root, *_ = make_tum(tmp_path / "seq")
    (root / "rgb" / f"{100 + 3 / 30:.6f}.png").unlink()
    with pytest.raises(DataError, match=r"rgb.txt:6: image 'rgb/100.100000.png'"):
        TUMDataset(root)


def test_malformed_lines_name_file_and_line(tmp_path):
    root, *_ = make_tum(tmp_path / "seq")
    with open(root / "depth.txt", "a") as f:
        f.write("100.5\n")
    with pytest.raises(DataError, match=r"depth.txt:7"):
        TUMDataset(root)
    root, *_ = make_tum(tmp_path / "seq2")
    lines = (root / "groundtruth.txt").read_text().splitlines()
    lines[3] = "100.0 1 2 3"
    (root / "groundtruth.txt").write_text("\n".join(lines))
    with pytest.raises(DataError, match=r"groundtruth.txt:4"):
        TUMDataset(root)


def test_nan_in_groundtruth(tmp_path):
    root, *_ = make_tum(tmp_path / "seq")
    lines = (root / "groundtruth.txt").read_text().splitlines()
    lines[5] = lines[5].rsplit(" ", 1)[0] + " nan"
    (root / "groundtruth.txt").write_text("\n".join(lines))
    with pytest.raises(DataError, match=r"groundtruth.txt:6.*non-finite"):
        TUMDataset(root)


def test_empty_sequence(tmp_path):
    root, *_ = make_tum(tmp_path / "seq", depth_t=100.0 + np.arange(5) / 30 + 0.5)
    with pytest.raises(DataError, match="no colour/depth pairs"):
        TUMDataset(root)


def test_bad_images_fail_at_load_naming_file(tmp_path):
    root, *_ = make_tum(tmp_path / "seq")
    ds = TUMDataset(root)  # listing is fine; content is checked when a frame is read
    bad8 = root / "depth" / f"{100.003:.6f}.png"
    cv2.imwrite(str(bad8), np.zeros((H, W), np.uint8))
    with pytest.raises(DataError, match="16-bit") as e:
        ds[0]
    assert str(bad8) in str(e.value)
    trunc = root / "rgb" / f"{100 + 1 / 30:.6f}.png"
    trunc.write_bytes(trunc.read_bytes()[:100])
    with pytest.raises(DataError, match="truncated") as e:
        ds[1]
    assert str(trunc) in str(e.value)
    small = root / "depth" / f"{100 + 2 / 30 + 0.003:.6f}.png"
    cv2.imwrite(str(small), np.zeros((H, W - 2), np.uint16))
    with pytest.raises(DataError, match="30x24 but its colour image") as e:
        ds[2]
    assert str(e.value).startswith(str(small))
    big = root / "rgb" / f"{100 + 3 / 30:.6f}.png"
    cv2.imwrite(str(big), np.zeros((H + 1, W, 3), np.uint8))
    with pytest.raises(DataError, match="intrinsics.json"):
        ds[3]


# --- the real fr1/rpy sample ---------------------------------------------------------------
def test_real_association_matches_reference(tum_root):
    t_rgb, *_ = read_file_list(tum_root / "rgb.txt")
    t_dep, *_ = read_file_list(tum_root / "depth.txt")
    ia, ib = associate(t_rgb, t_dep)
    ref = reference_associate(t_rgb.tolist(), t_dep.tolist())
    assert [(t_rgb[i], t_dep[j]) for i, j in zip(ia, ib)] == ref
    ds = TUMDataset(tum_root)
    assert len(ds) == len(ref) == 200
    np.testing.assert_array_equal(ds.timestamps(), [a for a, _ in ref])


def test_real_frame(tum_root):
    ds = TUMDataset(tum_root)
    f = ds[10]
    assert ds.camera == "tum_fr1"
    assert f.color.shape == (480, 640, 3) and f.color.dtype == np.float32
    assert f.depth.shape == (480, 640) and f.depth.dtype == np.float32
    assert 0.0 <= f.color.min() and f.color.max() <= 1.0 and f.color.std() > 0.05
    valid = f.depth[f.depth > 0]
    assert valid.size > 0.5 * f.depth.size  # Kinect v1 indoor: most pixels have depth
    assert 0.3 < np.median(valid) < 5.0 and valid.max() < 10.0


def test_real_resize_intrinsics(tum_root):
    ds = TUMDataset(tum_root, resolution=(320, 240), max_frames=2)
    f = ds[1]
    k = f.intrinsics
    assert f.color.shape == (240, 320, 3) and f.depth.shape == (240, 320)
    assert (k.width, k.height, k.dist) == (320, 240, ())
    np.testing.assert_allclose([k.fx, k.fy, k.cx, k.cy],
                               [517.3 / 2, 516.5 / 2, 318.6 / 2 - 0.25, 255.3 / 2 - 0.25])


def test_real_gt_poses_valid_and_match_slerp(tum_root):
    ds = TUMDataset(tum_root)
    poses = ds.gt_poses()
    s = ds.summary()
    assert s["gt_coverage"] == 1.0
    assert s["gt_span"][0] <= s["frame_span"][0] and s["frame_span"][1] <= s["gt_span"][1]
    assert is_valid_pose(torch.from_numpy(poses), atol=1e-6).all()
    # independent reference: scipy Slerp + np.interp on the raw file
    raw = np.loadtxt(tum_root / "groundtruth.txt")
    t = ds.timestamps()
    rot = Slerp(raw[:, 0], Rotation.from_quat(raw[:, 4:]))(t).as_matrix()
    trans = np.stack([np.interp(t, raw[:, 0], raw[:, k]) for k in (1, 2, 3)], axis=1)
    np.testing.assert_allclose(poses[:, :3, :3], rot, atol=1e-6)
    np.testing.assert_allclose(poses[:, :3, 3], trans, atol=1e-9)


def test_depth_scale_from_intrinsics_json(tmp_path):
    root, _, depths = make_tum(tmp_path / "a", intr={**FAKE_K, "depth_scale": 1000.0})
    np.testing.assert_allclose(TUMDataset(root)[0].depth, depths[0] / 1000.0, rtol=1e-6)
    root, *_ = make_tum(tmp_path / "b", intr={**FAKE_K, "depth_scale": "mm"})
    with pytest.raises(DataError, match=r"intrinsics.json: depth_scale must be a number"):
        TUMDataset(root)


def test_image_mask_marks_the_undistortion_border(tmp_path):
    w, h = 640, 480
    dist = [0.2624, -0.9531, -0.0054, 0.0026, 1.1633]  # the fr1 camera
    intr = dict(fx=517.3, fy=516.5, cx=318.6, cy=255.3, width=w, height=h, dist=dist)
    root, *_ = make_tum(tmp_path / "seq", rgb_t=[1.0], intr=intr, gt_t=None)
    cv2.imwrite(str(root / "rgb" / "1.000000.png"), np.full((h, w, 3), 200, np.uint8))
    cv2.imwrite(str(root / "depth" / "1.003000.png"), np.full((h, w), 5000, np.uint16))
    f = TUMDataset(root)[0]
    m = f.image_mask
    assert m.shape == (h, w) and m.dtype == bool
    # the undistorted image is black exactly where its source lies outside the image
    black = f.color.max(-1) == 0
    assert black.any() and not m[black].any()
    assert m[h // 2, w // 2] and not m[0, 0]
    assert 0.9 < m.mean() < 0.99
    small = TUMDataset(root, resolution=(320, 240))[0]
    assert small.image_mask.shape == (240, 320)
    # a resized pixel holds image only where all of its sources did
    assert not (small.image_mask & (small.color.max(-1) < 200 / 255 - 1e-3)).any()
    # a camera without distortion has no border
    root2, *_ = make_tum(tmp_path / "plain", rgb_t=[1.0], gt_t=None)
    assert TUMDataset(root2)[0].image_mask is None
