"""The shipped keypoint weights: corner accuracy, determinism, SLAM selector on TUM."""

import cv2
import numpy as np
import pytest
import torch

from neslam.nets.keypoint_net import KeypointNet, keypoint_pixel_selector


@pytest.fixture(scope="module")
def net():
    return KeypointNet.from_pretrained()


def _polygon_image(corners, h=120, w=160, fg=0.85, bg=0.2):
    img = np.full((h, w), bg, np.float32)
    cv2.fillPoly(img, [np.asarray(corners, np.int32)], fg)
    return img


@pytest.mark.parametrize("corners", [
    [(40, 30), (120, 25), (110, 95), (35, 85)],
    [(80, 15), (140, 100), (25, 90)],
    [(30, 40), (70, 20), (130, 45), (115, 100), (50, 105)],
])
def test_detects_polygon_corners_within_2px(net, corners):
    out = net.detect(_polygon_image(corners), k=50)
    uv = out["uv"]
    assert len(uv) >= len(corners)
    d = torch.cdist(torch.tensor(corners, dtype=torch.float32), uv)
    assert (d.min(1).values <= 2.0).all(), d.min(1).values
    # the strongest detections are the corners, not points along the edges
    top = uv[: len(corners)]
    assert (torch.cdist(top, torch.tensor(corners, dtype=torch.float32)).min(1).values
            <= 2.0).all()


def test_no_corners_on_ellipse_or_flat(net):
    img = np.full((120, 160), 0.2, np.float32)
    cv2.ellipse(img, (80, 60), (45, 30), 20, 0, 360, 0.85, -1)
    assert len(net.detect(img, k=50, threshold=0.1)["uv"]) <= 2
    assert len(net.detect(np.full((120, 160), 0.5, np.float32), k=50)["uv"]) == 0


def test_deterministic(net):
    img = _polygon_image([(40, 30), (120, 25), (110, 95), (35, 85)])
    a, b = net.detect(img), net.detect(img)
    assert torch.equal(a["uv"], b["uv"]) and torch.equal(a["desc"], b["desc"])


def test_selector_on_tum_frame(net, tum_root):
    from neslam.data import TUMDataset

    ds = TUMDataset(tum_root, resolution=(320, 240), max_frames=1)
    frame = ds[0]
    sel = keypoint_pixel_selector(net)
    uv = sel(frame, 200)
    assert uv.shape == (200, 2)
    assert sel.last_n_keypoints > 100  # a textured office: mostly real keypoints
    assert (frame.depth[uv[:, 1].long(), uv[:, 0].long()] > 0).all()
