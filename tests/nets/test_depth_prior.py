"""LearnedDepthPrior: the SLAM hook, its fallbacks, online update; the shipped weights."""

import numpy as np
import pytest
import torch

from neslam.data.frame import RGBDFrame
from neslam.errors import ShapeError
from neslam.geometry import preset
from neslam.nets import DepthCompletionNet, DepthNetConfig, LearnedDepthPrior


@pytest.fixture
def small_net():
    torch.manual_seed(0)
    return DepthCompletionNet(DepthNetConfig(iterations=2)).eval()


def _frame(H=32, W=40, seed=0):
    rng = np.random.default_rng(seed)
    intr = preset("tum_fr1").resize(W, H)
    color = rng.random((H, W, 3), dtype=np.float32)
    depth = rng.uniform(1, 3, (H, W)).astype(np.float32)
    depth[rng.random((H, W)) < 0.2] = 0
    return RGBDFrame(color=color, depth=depth, intrinsics=intr)


def test_hook_outputs(small_net):
    f = _frame()
    D, S = LearnedDepthPrior(small_net)(f)
    assert D.shape == S.shape == (32, 40) and D.dtype == S.dtype == np.float32
    assert np.isfinite(D).all() and (S > 0).all()
    Dt, St = LearnedDepthPrior(small_net, output="torch")(f)
    assert torch.is_tensor(Dt) and np.allclose(Dt.numpy(), D)


def test_fallbacks_and_errors(small_net):
    prior = LearnedDepthPrior(small_net)
    f = _frame()
    f.depth[:] = 0.0
    with pytest.warns(RuntimeWarning, match="no learned prior"):
        D, S = prior(f)
    assert (D == 0).all() and (S == 0).all()
    g = _frame()
    g.depth[:5] = np.nan
    g.depth[5:8] = np.inf
    g.color[0, 0] = np.nan
    D, S = prior(g)
    assert np.isfinite(D).all() and np.isfinite(S).all()
    with pytest.raises(ShapeError, match="differ in size"):
        prior.predict(g.color, g.depth[:-1])
    with pytest.raises(ShapeError):
        LearnedDepthPrior(small_net, output="list")


def test_online_update_moves_a_copy_only(small_net):
    before = {k: v.clone() for k, v in small_net.state_dict().items()}
    f = _frame()
    assert LearnedDepthPrior(small_net).update(f, f.depth) is None  # off by default
    prior = LearnedDepthPrior(small_net, online=True, lr=1e-3)
    target = np.where(f.depth > 0, f.depth + 0.05, 0).astype(np.float32)
    l0 = prior.update(f, target)
    assert np.isfinite(l0) and prior.n_updates == 1
    moved = any(not torch.equal(v, prior.net.state_dict()[k]) for k, v in before.items())
    assert moved
    assert all(torch.equal(v, small_net.state_dict()[k]) for k, v in before.items())
    assert prior.update(f, lambda D, S: (D - 2.0).abs().mean()) is not None
    assert prior.update(f, lambda D, S: D.sum() * float("nan")) is None  # dropped step


def test_pretrained_beats_raw_noise_on_held_out_frame():
    from neslam.data.synth import NOISE_PRESETS, add_depth_noise
    from neslam.nets.depth_data import render_scene

    color, clean = render_scene(977, 1)  # a seed no training scene uses
    noisy = add_depth_noise(clean[0], np.random.default_rng(5), NOISE_PRESETS["default"])
    prior = LearnedDepthPrior()
    D, S = prior.predict(color[0], noisy)
    m = (noisy > 0) & (clean[0] > 0)
    raw = np.abs(noisy - clean[0])[m].mean()
    net = np.abs(D - clean[0])[m].mean()
    assert net < 0.6 * raw, (net, raw)
    hole = (noisy == 0) & (clean[0] > 0)
    assert np.abs(D - clean[0])[hole].mean() < 0.05  # holes filled to within 5 cm on average


def test_prior_images_are_written(tmp_path):
    import cv2

    from neslam.nets.depth_prior import colorize, write_prior_images

    D = np.linspace(0.5, 3.0, 12 * 16, dtype=np.float32).reshape(12, 16)
    D[0, 0] = np.nan
    S = np.zeros_like(D)
    pd, ps = write_prior_images(tmp_path / "prior", 7, D, S, max_depth=4.0)
    assert pd.name == "000007_depth.png" and ps.name == "000007_std.png"
    img = cv2.imread(str(pd))
    assert img.shape == (12, 16, 3) and (img[0, 0] == 0).all() and img[5, 5].any()
    assert not cv2.imread(str(ps)).any()  # all-zero S: black, not a stretched colour map
    assert colorize(D)[6:].reshape(-1, 3).std(0).sum() > 0  # a ramp is not one colour
    assert not list((tmp_path / "prior").glob("*.tmp*"))
