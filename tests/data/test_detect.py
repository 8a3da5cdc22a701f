"""Layout detection: each layout opens with its loader; anything else says what was missing."""

import cv2
import numpy as np
import pytest

from neslam.data import (
    ReplicaDataset,
    ScanNetDataset,
    TUMDataset,
    detect_layout,
    open_dataset,
)
from neslam.errors import DataError

W, H = 16, 12


def _rgb(path):
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.full((H, W, 3), 128, np.uint8))


def _depth(path):
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.full((H, W), 3000, np.uint16))


def make_tum(root):
    _rgb(root / "rgb" / "1.0.png")
    _depth(root / "depth" / "1.0.png")
    (root / "rgb.txt").write_text("1.0 rgb/1.0.png\n")
    (root / "depth.txt").write_text("1.0 depth/1.0.png\n")
    (root / "intrinsics.json").write_text(
        '{"fx": 10, "fy": 10, "cx": 7.5, "cy": 5.5, "width": 16, "height": 12}')
    return root


def make_replica(root):
    _rgb(root / "results" / "frame000000.jpg")
    _depth(root / "results" / "depth000000.png")
    np.savetxt(root / "traj.txt", np.eye(4).reshape(1, 16))
    (root / "cam_params.json").write_text(
        '{"camera": {"w": 16, "h": 12, "fx": 10, "fy": 10, "cx": 7.5, "cy": 5.5}}')
    return root


def make_scannet(root):
    _rgb(root / "color" / "0.jpg")
    _depth(root / "depth" / "0.png")
    (root / "pose").mkdir()
    np.savetxt(root / "pose" / "0.txt", np.eye(4))
    return root


@pytest.mark.parametrize("make,layout,cls", [(make_tum, "tum", TUMDataset),
                                             (make_replica, "replica", ReplicaDataset),
                                             (make_scannet, "scannet", ScanNetDataset)])
def test_each_layout_opens_with_its_loader(tmp_path, make, layout, cls):
    root = make(tmp_path / "seq")
    assert detect_layout(root) == layout
    ds = open_dataset(root, resolution=(8, 6))
    assert type(ds) is cls and len(ds) == 1
    f = ds[0]
    assert f.color.shape == (6, 8, 3)
    np.testing.assert_allclose(f.depth[f.depth > 0].mean(), 3000 / ds.depth_scale, rtol=1e-6)


def test_scannet_frames_subfolder(tmp_path):
    make_scannet(tmp_path / "scene0000_00" / "frames")
    assert detect_layout(tmp_path / "scene0000_00") == "scannet"


def test_real_tum(tum_root):
    ds = open_dataset(tum_root, stride=10)
    assert isinstance(ds, TUMDataset) and len(ds) == 20


def test_unknown_layout_lists_what_was_looked_for(tmp_path):
    (tmp_path / "results").mkdir()  # half a Replica scene: no traj.txt
    with pytest.raises(DataError) as e:
        open_dataset(tmp_path)
    msg = str(e.value)
    assert msg.startswith(str(tmp_path))
    for wanted in ("rgb.txt", "results/ + traj.txt", "color/ + depth/ + pose/"):
        assert wanted in msg
    with pytest.raises(DataError, match="not found"):
        open_dataset(tmp_path / "missing")
    (tmp_path / "file").write_text("x")
    with pytest.raises(DataError, match="not found"):
        open_dataset(tmp_path / "file")
