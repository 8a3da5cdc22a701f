"""DepthCompletionNet: shapes, gradients, the NLL, hole filling, weights I/O, determinism."""

import numpy as np
import pytest
import torch

from neslam.errors import ConfigError, DataError, ShapeError
from neslam.nets.depth_completion import (
    DepthCompletionNet,
    DepthNetConfig,
    gaussian_nll,
    inpaint_fill,
    masked_pyramid_fill,
    nearest_fill,
)


def _inputs(B=1, H=37, W=53, seed=0):
    g = torch.Generator().manual_seed(seed)
    rgb = torch.rand(B, 3, H, W, generator=g)
    d = 1.0 + 2.0 * torch.rand(B, 1, H, W, generator=g)
    d[torch.rand(B, 1, H, W, generator=g) < 0.2] = 0.0
    return rgb, d


@pytest.mark.parametrize("hw", [(37, 53), (16, 16), (21, 64)])
def test_output_shapes_any_size(hw):
    net = DepthCompletionNet().eval()
    rgb, d = _inputs(2, *hw)
    with torch.no_grad():
        out = net(rgb, d)
    for k in ("depth", "std", "depth_init", "std_init", "confidence"):
        assert out[k].shape == (2, 1, *hw), k
        assert torch.isfinite(out[k]).all(), k
    assert out["affinity"].shape == (2, 9, *hw) and out["offsets"].shape == (2, 16, *hw)
    assert (out["std"] >= net.cfg.s_floor).all() and (out["depth"] > 0).all()


def test_gradient_reaches_every_part():
    net = DepthCompletionNet(DepthNetConfig(iterations=2)).train()
    # the heads' last convs start at zero (which blocks gradient to the trunk at step 0)
    for head in (net.depth_head, net.std_head, net.guide_head):
        torch.nn.init.normal_(head[-1].weight, std=1e-2)
    rgb, d = _inputs(2, 32, 48)
    out = net(rgb, d)
    loss = gaussian_nll(out["depth"], out["std"], d + 0.01)
    loss.backward()
    for name in ("stem.0.weight", "encoder.3.0.conv1.weight", "context.fuse.0.0.weight",
                 "depth_head.0.0.weight", "std_head.0.0.weight", "guide_head.0.0.weight"):
        g = dict(net.named_parameters())[name].grad
        assert g is not None and g.abs().sum() > 0, name


def test_nll_matches_hand_formula():
    rng = np.random.default_rng(1)
    D = rng.uniform(1, 3, (4, 5)).astype(np.float32)
    S = rng.uniform(0.01, 0.2, (4, 5)).astype(np.float32)
    gt = rng.uniform(1, 3, (4, 5)).astype(np.float32)
    gt[0, :3] = 0.0
    gt[1, 1] = np.nan
    ok = np.isfinite(gt) & (gt > 0)
    ref = np.mean(np.log(S[ok] ** 2) + (D[ok] - gt[ok]) ** 2 / S[ok] ** 2)
    got = gaussian_nll(torch.from_numpy(D), torch.from_numpy(S), torch.from_numpy(gt))
    assert float(got) == pytest.approx(ref, rel=1e-5)
    assert float(gaussian_nll(torch.ones(3), torch.ones(3), torch.zeros(3))) == 0.0


def test_pyramid_fill_keeps_valid_and_fills_holes():
    d = torch.full((1, 1, 20, 30), 2.0)
    d[..., :, 15:] = 3.0
    d[..., 5:12, 5:25] = 0.0
    f = masked_pyramid_fill(d)
    valid = d > 0
    assert torch.equal(f[valid], d[valid])
    assert (f[~valid] >= 2.0 - 1e-6).all() and (f[~valid] <= 3.0 + 1e-6).all()
    assert (masked_pyramid_fill(torch.zeros(1, 1, 8, 8)) == 0).all()


def test_nearest_fill_matches_brute_force():
    rng = np.random.default_rng(0)
    d = np.where(rng.random((2, 1, 13, 17)) < 0.15, 1.0 + rng.random((2, 1, 13, 17)), 0.0)
    d[1] = 0.0  # an image with nothing to fill from stays empty
    f = nearest_fill(torch.from_numpy(d).float()).numpy()
    assert (f[1] == 0).all()
    img, out = d[0, 0], f[0, 0]
    vy, vx = np.nonzero(img > 0)
    for y, x in zip(*np.nonzero(img <= 0)):
        dist = np.hypot(vy - y, vx - x)
        # the fill is the value of a valid pixel at the least distance (ties: any of them)
        at = np.isclose(img[vy, vx], out[y, x], atol=1e-6) & np.isclose(dist, dist.min())
        assert at.any()
    assert np.array_equal(out[img > 0], img[img > 0].astype(np.float32))


def test_inpaint_fill_keeps_valid_and_stays_within_the_edge():
    d = torch.full((1, 1, 20, 30), 2.0)
    d[..., :, 15:] = 3.0
    d[..., 5:12, 5:25] = 0.0
    f = inpaint_fill(d)
    valid = d > 0
    assert torch.allclose(f[valid], d[valid], atol=2e-4)  # 0.2 mm steps
    assert (f[~valid] >= 2.0 - 1e-3).all() and (f[~valid] <= 3.0 + 1e-3).all()


@pytest.mark.parametrize("base", ["pyramid", "nearest", "telea"])
def test_untrained_heads_start_from_the_base_fill(base):
    from neslam.nets.depth_completion import BASE_FILLS

    net = DepthCompletionNet(DepthNetConfig(base_fill=base, iterations=0)).eval()
    rgb, d = _inputs(1, 32, 48)
    with torch.no_grad():
        out = net(rgb, d)
    assert torch.allclose(out["depth_init"], BASE_FILLS[base](d), atol=1e-5)
    with pytest.raises(ConfigError, match="base_fill"):
        DepthNetConfig(base_fill="bilinear")


def test_non_finite_input_and_bad_shapes():
    net = DepthCompletionNet().eval()
    rgb, d = _inputs(1, 24, 32)
    rgb[..., 0, 0] = float("nan")
    d[..., 1, :5] = float("inf")
    d[..., 2, :5] = float("nan")
    d[..., 3, :5] = -1.0
    with torch.no_grad():
        out = net(rgb, d)
    assert torch.isfinite(out["depth"]).all() and torch.isfinite(out["std"]).all()
    with pytest.raises(ShapeError):
        net(rgb, d[..., :20])
    with pytest.raises(ShapeError):
        net(rgb[:, :2], d)
    with pytest.raises(ConfigError):
        DepthNetConfig(width="huge")


def test_deterministic():
    torch.manual_seed(3)
    a = DepthCompletionNet().eval()
    torch.manual_seed(3)
    b = DepthCompletionNet().eval()
    rgb, d = _inputs()
    with torch.no_grad():
        assert torch.equal(a(rgb, d)["depth"], b(rgb, d)["depth"])
        assert torch.equal(a(rgb, d)["std"], a(rgb, d)["std"])


def test_paper_widths():
    net = DepthCompletionNet(DepthNetConfig(width="paper"))
    assert [lv[0].conv1.out_channels for lv in net.encoder] == [64, 256, 512, 1024]
    assert net.up1.conv[0].out_channels == 512 and net.up4.conv[0].out_channels == 64


def test_checkpoint_roundtrip_and_corrupt_file(tmp_path):
    torch.manual_seed(0)
    net = DepthCompletionNet(DepthNetConfig(iterations=3)).eval()
    p = tmp_path / "w.pt"
    torch.save(net.checkpoint({"note": "x"}, half=False), p)
    back = DepthCompletionNet.from_pretrained(p)
    assert back.cfg.iterations == 3 and back.meta == {"note": "x"}
    rgb, d = _inputs()
    with torch.no_grad():
        torch.testing.assert_close(back(rgb, d)["depth"], net(rgb, d)["depth"])
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(DataError, match="bad.pt"):
        DepthCompletionNet.from_pretrained(bad)
    with pytest.raises(DataError, match="missing.pt"):
        DepthCompletionNet.from_pretrained(tmp_path / "missing.pt")
