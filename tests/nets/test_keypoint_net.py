"""KeypointNet: heatmap properties, NMS vs brute force, labels <-> cells, descriptors, I/O."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from neslam.errors import DataError, ShapeError
from neslam.nets.keypoint_losses import cell_mask, descriptor_loss, detector_loss
from neslam.nets.keypoint_net import (
    KeypointNet,
    KeypointNetConfig,
    keypoint_map_to_labels,
    keypoint_pixel_selector,
    labels_to_keypoint_map,
    logits_to_heatmap,
    nms,
    sample_descriptors,
    topk_keypoints,
)

TINY = KeypointNetConfig((4, 8, 8, 16), 16, 8)


def test_heatmap_shape_and_softmax():
    net = KeypointNet(TINY).eval()
    img = torch.rand(2, 1, 40, 56)
    out = net(img)
    assert out["logits"].shape == (2, 65, 5, 7)
    assert out["heatmap"].shape == (2, 1, 40, 56)
    assert out["desc"].shape == (2, 8, 5, 7)
    torch.testing.assert_close(out["desc"].norm(dim=1), torch.ones(2, 5, 7))
    # each cell's 64 heat values + its dustbin probability sum to one
    prob = torch.softmax(out["logits"], 1)
    cell_sum = F.avg_pool2d(out["heatmap"], 8) * 64 + prob[:, 64:]
    torch.testing.assert_close(cell_sum, torch.ones_like(cell_sum))
    assert (out["heatmap"] >= 0).all() and (out["heatmap"] <= 1).all()


def test_heatmap_pixel_order_matches_cell_channel():
    logits = torch.full((1, 65, 2, 3), -20.0)
    logits[0, 8 * 5 + 2, 1, 2] = 20.0  # cell (1, 2), in-cell row 5, col 2
    heat = logits_to_heatmap(logits)[0, 0]
    v, u = divmod(int(heat.argmax()), heat.shape[1])
    assert (u, v) == (2 * 8 + 2, 1 * 8 + 5)


def test_odd_size_is_padded_and_cropped():
    net = KeypointNet(TINY).eval()
    out = net(torch.rand(1, 1, 37, 50))
    assert out["heatmap"].shape == (1, 1, 37, 50)
    assert out["logits"].shape == (1, 65, 5, 7)
    with pytest.raises(ShapeError):
        net(torch.rand(1, 3, 32, 32))


@pytest.mark.parametrize("radius", [1, 2, 4])
def test_nms_matches_brute_force(radius):
    g = torch.Generator().manual_seed(radius)
    heat = torch.rand(2, 1, 23, 31, generator=g)
    got = nms(heat, radius)
    H, W = heat.shape[-2:]
    ref = torch.zeros_like(heat)
    for b in range(2):
        for y in range(H):
            for x in range(W):
                y0, x0 = max(0, y - radius), max(0, x - radius)
                win = heat[b, 0, y0:y + radius + 1, x0:x + radius + 1]
                if heat[b, 0, y, x] >= win.max():
                    ref[b, 0, y, x] = heat[b, 0, y, x]
    torch.testing.assert_close(got, ref)


def test_topk_border_threshold_order():
    heat = torch.zeros(1, 1, 40, 40)
    pts = [(10, 12, 0.9), (30, 20, 0.5), (2, 20, 0.95), (20, 33, 0.3), (25, 8, 0.01)]
    for u, v, s in pts:
        heat[0, 0, v, u] = s
    (uv, sc), = topk_keypoints(heat, k=2, threshold=0.015, nms_radius=3, border=4)
    # (2, 20) is in the border, (25, 8) below threshold, k=2 keeps the best two
    assert uv.tolist() == [[10.0, 12.0], [30.0, 20.0]]
    assert sc.tolist() == pytest.approx([0.9, 0.5])
    (uv_all, _), = topk_keypoints(heat, k=10, threshold=0.015, nms_radius=3, border=0)
    assert len(uv_all) == 4


def test_labels_cell_round_trip():
    g = torch.Generator().manual_seed(0)
    labels = torch.randint(0, 65, (3, 6, 7), generator=g)
    kmap = labels_to_keypoint_map(labels)
    assert kmap.shape == (3, 48, 56)
    assert int(kmap.sum()) == int((labels < 64).sum())
    torch.testing.assert_close(keypoint_map_to_labels(kmap), labels)


def test_labels_pick_one_of_several_keypoints():
    kmap = torch.zeros(1, 8, 8)
    kmap[0, 1, 2] = kmap[0, 6, 3] = 1
    first = keypoint_map_to_labels(kmap)
    assert first.item() == 1 * 8 + 2
    picks = {keypoint_map_to_labels(kmap, torch.Generator().manual_seed(s)).item()
             for s in range(20)}
    assert picks == {1 * 8 + 2, 6 * 8 + 3}
    with pytest.raises(ShapeError):
        keypoint_map_to_labels(torch.zeros(1, 10, 8))


def test_detector_loss_reference_and_mask():
    g = torch.Generator().manual_seed(1)
    logits = torch.randn(2, 65, 3, 4, generator=g)
    labels = torch.randint(0, 65, (2, 3, 4), generator=g)
    logp = torch.log_softmax(logits, 1)
    ref = -torch.gather(logp, 1, labels[:, None])[:, 0]
    torch.testing.assert_close(detector_loss(logits, labels), ref.mean())
    valid = torch.zeros(2, 3, 4, dtype=torch.bool)
    valid[1, 2, 3] = True
    torch.testing.assert_close(detector_loss(logits, labels, valid), ref[1, 2, 3])


def test_cell_mask_fraction():
    m = torch.ones(1, 1, 16, 16)
    m[..., :4, :8] = 0  # half of cell (0, 0) invalid
    assert cell_mask(m).tolist() == [[[False, True], [True, True]]]
    assert cell_mask(m, 0.5).all()


def test_descriptor_loss_prefers_consistent_descriptors():
    g = torch.Generator().manual_seed(2)
    d = F.normalize(torch.randn(1, 16, 4, 5, generator=g), dim=1)
    eye = torch.eye(3)[None]
    same = descriptor_loss(d, d, eye)
    shuffled = d.flatten(2)[..., torch.randperm(20, generator=g)].reshape(d.shape)
    assert same < descriptor_loss(d, shuffled, eye)


def test_sample_descriptors_at_cell_centres():
    g = torch.Generator().manual_seed(3)
    desc = torch.randn(8, 3, 4, generator=g)
    uv = torch.tensor([[8 * 2 + 3.5, 8 * 1 + 3.5], [3.5, 3.5]])
    got = sample_descriptors(desc, uv)
    ref = F.normalize(torch.stack([desc[:, 1, 2], desc[:, 0, 0]]), dim=1)
    torch.testing.assert_close(got, ref)


def test_save_load_round_trip_and_determinism(tmp_path):
    torch.manual_seed(0)
    net = KeypointNet(TINY).eval()
    img = torch.rand(1, 1, 32, 40)
    a = net(img)["heatmap"]
    net.save(tmp_path / "k.pt", {"note": "x"})
    net2 = KeypointNet.load(tmp_path / "k.pt")
    assert net2.meta == {"note": "x"}
    # weights are stored in half precision to keep the shipped file small
    torch.testing.assert_close(net2(img)["heatmap"], a, atol=2e-3, rtol=0)
    torch.testing.assert_close(net2(img)["heatmap"], net2(img)["heatmap"], atol=0, rtol=0)
    with pytest.raises(DataError, match="missing.pt"):
        KeypointNet.load(tmp_path / "missing.pt")
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(DataError, match="bad.pt"):
        KeypointNet.load(tmp_path / "bad.pt")


def test_pixel_selector_fills_with_valid_depth():
    from neslam.data.frame import RGBDFrame
    from neslam.geometry import Intrinsics

    net = KeypointNet(TINY).eval()
    intr = Intrinsics(50, 50, 20, 16, 40, 32)
    depth = np.zeros((32, 40), np.float32)
    depth[:, 20:] = 1.0
    frame = RGBDFrame(np.zeros((32, 40, 3), np.float32), depth, intr)  # textureless
    sel = keypoint_pixel_selector(net, threshold=0.99)
    uv = sel(frame, 50)
    assert uv.shape == (50, 2)
    assert sel.last_n_keypoints == 0
    assert (depth[uv[:, 1].long(), uv[:, 0].long()] > 0).all()
    torch.testing.assert_close(keypoint_pixel_selector(net, threshold=0.99)(frame, 50), uv)
