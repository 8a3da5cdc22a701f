"""Image and text I/O: round trips against raw cv2, and every kind of bad file."""

import json

import cv2
import numpy as np
import pytest

from neslam.data.io import (
    check_same_size,
    read_color,
    read_depth,
    read_intrinsics_json,
    read_matrix,
    write_color,
    write_depth,
)
from neslam.errors import DataError


def test_color_roundtrip_is_rgb(tmp_path):
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)
    path = tmp_path / "c.png"
    write_color(path, img)
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(raw[..., ::-1], img)  # on disk BGR, as OpenCV writes
    out = read_color(path)
    assert out.dtype == np.float32 and out.shape == (12, 16, 3)
    np.testing.assert_allclose(out, img / 255.0, atol=1e-7)


def test_write_color_float_clips(tmp_path):
    img = np.array([[[-0.5, 0.5, 2.0]]], dtype=np.float32)
    write_color(tmp_path / "c.png", img)
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "c.png"))[0, 0], [255, 128, 0])


def test_read_color_expands_grey(tmp_path):
    cv2.imwrite(str(tmp_path / "g.png"), np.full((4, 5), 51, np.uint8))
    out = read_color(tmp_path / "g.png")
    assert out.shape == (4, 5, 3)
    np.testing.assert_allclose(out, 0.2, atol=1e-6)


def test_depth_roundtrip_against_raw(tmp_path):
    rng = np.random.default_rng(1)
    depth = rng.uniform(0.1, 5.0, (10, 14)).astype(np.float32)
    depth[0, :3] = 0.0
    path = tmp_path / "d.png"
    write_depth(path, depth, 5000.0)
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16
    np.testing.assert_array_equal(raw, np.round(depth.astype(np.float64) * 5000).astype(np.uint16))
    out = read_depth(path, 5000.0)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out, raw / 5000.0, rtol=1e-6)
    assert np.abs(out - depth).max() <= 0.5 / 5000 + 1e-6
    assert (out[0, :3] == 0).all()


def test_write_depth_clips_and_zeroes_invalid(tmp_path):
    depth = np.array([[np.nan, -1.0, np.inf, 100.0, 1.0]])
    write_depth(tmp_path / "d.png", depth, 1000.0)
    raw = cv2.imread(str(tmp_path / "d.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(raw[0], [0, 0, 0, 65535, 1000])


def test_writes_are_atomic(tmp_path):
    path = tmp_path / "d.jpg"
    with pytest.raises(DataError, match="png"):
        write_depth(path, np.ones((4, 4)), 1000.0)
    with pytest.raises(DataError, match="non-finite"):
        write_color(tmp_path / "c.png", np.full((2, 2, 3), np.nan))
    write_depth(tmp_path / "ok.png", np.ones((4, 4)), 1000.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ok.png"]  # no temp files left


def _png16(path, shape=(6, 8)):
    cv2.imwrite(str(path), np.full(shape, 1000, np.uint16))
    return path


def test_read_depth_rejects_8bit(tmp_path):
    path = tmp_path / "d8.png"
    cv2.imwrite(str(path), np.full((6, 8), 10, np.uint8))
    with pytest.raises(DataError, match="16-bit") as e:
        read_depth(path, 5000.0)
    assert str(path) in str(e.value)


def test_read_depth_rejects_colour(tmp_path):
    path = tmp_path / "d3.png"
    cv2.imwrite(str(path), np.full((6, 8, 3), 1000, np.uint16))
    with pytest.raises(DataError, match="single-channel") as e:
        read_depth(path, 5000.0)
    assert str(path) in str(e.value)


@pytest.mark.parametrize("cut", [0.5, 0.95])
def test_truncated_png(tmp_path, cut):
    path = _png16(tmp_path / "d.png", (40, 50))
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * cut)])
    with pytest.raises(DataError, match="corrupt or truncated") as e:
        read_depth(path, 5000.0)
    assert str(path) in str(e.value)
    with pytest.raises(DataError, match="corrupt or truncated"):
        read_color(path)


def test_missing_and_empty_files(tmp_path):
    with pytest.raises(DataError, match="not found") as e:
        read_color(tmp_path / "nope.png")
    assert "nope.png" in str(e.value)
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(DataError, match="empty"):
        read_depth(tmp_path / "empty.png", 1000.0)
    with pytest.raises(DataError, match="scale"):
        read_depth(_png16(tmp_path / "d.png"), 0.0)


def test_check_same_size_names_depth(tmp_path):
    with pytest.raises(DataError, match="8x6") as e:
        check_same_size(np.zeros((6, 8)), tmp_path / "d.png", np.zeros((5, 8, 3)), "c.png")
    assert str(e.value).startswith(str(tmp_path / "d.png"))
    check_same_size(np.zeros((5, 8)), "d", np.zeros((5, 8, 3)), "c")


def test_read_matrix(tmp_path):
    T = np.arange(16, dtype=float).reshape(4, 4) / 7
    np.savetxt(tmp_path / "T.txt", T)
    np.testing.assert_allclose(read_matrix(tmp_path / "T.txt"), T, rtol=1e-12)
    np.savetxt(tmp_path / "K.txt", T[:3, :3])
    assert read_matrix(tmp_path / "K.txt", shapes=((4, 4), (3, 3))).shape == (3, 3)
    with pytest.raises(DataError, match="4x4"):
        read_matrix(tmp_path / "K.txt")
    (tmp_path / "bad.txt").write_text("1 2 3 4\n1 2 3\n1 2 3 4\n1 2 3 4\n")
    with pytest.raises(DataError, match=r"bad.txt:2"):
        read_matrix(tmp_path / "bad.txt")
    (tmp_path / "word.txt").write_text("# c\n1 2 x 4\n")
    with pytest.raises(DataError, match=r"word.txt:2.*non-numeric"):
        read_matrix(tmp_path / "word.txt")


def test_read_intrinsics_json(tmp_path):
    good = dict(fx=100.0, fy=101.0, cx=31.5, cy=23.5, width=64, height=48, dist=[0.1, 0, 0, 0])
    (tmp_path / "i.json").write_text(json.dumps({**good, "depth_scale": 1000}))
    intr, extras = read_intrinsics_json(tmp_path / "i.json")
    assert (intr.fx, intr.cy, intr.width, intr.dist) == (100.0, 23.5, 64, (0.1, 0, 0, 0))
    assert extras["depth_scale"] == 1000
    (tmp_path / "m.json").write_text(json.dumps({k: v for k, v in good.items() if k != "fy"}))
    with pytest.raises(DataError, match="fy"):
        read_intrinsics_json(tmp_path / "m.json")
    (tmp_path / "n.json").write_text(json.dumps({**good, "fx": -1}))
    with pytest.raises(DataError, match="n.json"):
        read_intrinsics_json(tmp_path / "n.json")
    (tmp_path / "b.json").write_text("{fx: 1")
    with pytest.raises(DataError, match="JSON"):
        read_intrinsics_json(tmp_path / "b.json")
