import numpy as np
import pytest
import torch

from neslam.data.frame import RGBDFrame
from neslam.errors import DataError
from neslam.geometry import Intrinsics
from neslam.slam.config import PriorConfig
from neslam.slam.priors import (
    ConstantDepthPrior,
    RandomPixelSelector,
    prior_from_config,
    sample_pixels,
    sensor_depth_std,
)

INTR = Intrinsics(40.0, 40.0, 19.5, 14.5, 40, 30)


def frame(depth):
    return RGBDFrame(np.zeros((30, 40, 3), np.float32), depth.astype(np.float32), INTR)


def test_sensor_std_formula_and_missing():
    z = np.array([[0.0, 0.4, 1.0, 3.0]], np.float32)
    s = sensor_depth_std(torch.from_numpy(z), floor=0.0).numpy()
    ref = 0.0012 + 0.0019 * (z - 0.4) ** 2
    np.testing.assert_allclose(s[0, 1:], ref[0, 1:], rtol=1e-6)
    assert s[0, 0] == 0.0
    assert sensor_depth_std(torch.from_numpy(z), floor=0.01).numpy()[0, 1] == np.float32(0.01)


def test_priors_clean_bad_depth():
    d = np.full((30, 40), 2.0, np.float32)
    d[0, 0], d[0, 1], d[0, 2] = np.nan, -1.0, np.inf
    D, S = prior_from_config(PriorConfig())(frame(d))
    assert D.shape == (30, 40) and torch.isfinite(D).all() and torch.isfinite(S).all()
    assert (D[0, :3] == 0).all() and (S[0, :3] == 0).all() and (S[1:] > 0).all()
    D, S = ConstantDepthPrior(0.05)(frame(d))
    assert torch.allclose(S[1:], torch.tensor(0.05))


def test_sample_pixels_only_valid_and_fallback():
    valid = torch.zeros(30, 40, dtype=torch.bool)
    valid[10, 20] = valid[5, 7] = True
    uv = sample_pixels(valid, 50, torch.Generator().manual_seed(0))
    assert uv.shape == (50, 2)
    assert set(map(tuple, uv.long().tolist())) <= {(20, 10), (7, 5)}
    none = sample_pixels(torch.zeros(30, 40, dtype=torch.bool), 200, edge=4)
    assert none[:, 0].min() >= 4 and none[:, 0].max() <= 35 and none[:, 1].max() <= 25


def test_selector_is_seeded():
    f = frame(np.full((30, 40), 1.0))
    a = RandomPixelSelector(3)(f, 20)
    b = RandomPixelSelector(3)(f, 20)
    assert torch.equal(a, b) and not torch.equal(a, RandomPixelSelector(4)(f, 20))


def test_learned_prior_from_config_fills_holes_with_floored_std(tiny_room):
    from neslam.data import open_dataset

    f = open_dataset(tiny_room)[0]
    cfg = PriorConfig(kind="learned", floor=0.01)
    D, S = prior_from_config(cfg)(f)
    assert D.shape == f.depth.shape and torch.isfinite(D).all() and torch.isfinite(S).all()
    holes = torch.from_numpy(f.depth == 0)
    assert holes.any() and (D[holes] > 0).float().mean() > 0.9  # the net completes holes
    assert (S[D > 0] >= 0.01 - 1e-7).all()
    clean = torch.from_numpy(f.depth_clean)
    ok = (D > 0) & (clean > 0)
    assert (D[ok] - clean[ok]).abs().median() < 0.05


def test_learned_prior_without_hole_filling_keeps_the_sensor_holes(tiny_room):
    from neslam.data import open_dataset

    f = open_dataset(tiny_room)[0]
    dense, _ = prior_from_config(PriorConfig(kind="learned"))(f)
    D, S = prior_from_config(PriorConfig(kind="learned", fill_holes=False))(f)
    holes = torch.from_numpy(f.depth == 0)
    assert holes.any() and (D[holes] == 0).all() and (dense[holes] > 0).any()
    assert torch.equal(D[~holes], dense[~holes])  # the measured pixels are denoised alike
    assert torch.isfinite(S).all()


def test_learned_prior_falls_back_to_the_sensor_prior_on_too_sparse_depth(tmp_path):
    d = np.zeros((30, 40), np.float32)
    d[3, 4] = 1.5  # 1 of 1200 pixels: under min_valid (1 %)
    prior = prior_from_config(PriorConfig(kind="learned", floor=0.01))
    D, S = prior(frame(d))
    assert prior.fallbacks == 1
    assert D[3, 4] == 1.5 and S[3, 4] == np.float32(0.01) and (D > 0).sum() == 1
    D, S = prior(frame(np.full((30, 40), 1.5)))  # dense: the net
    assert prior.fallbacks == 1 and (D > 0).all()
    bad = PriorConfig(kind="learned", weights=str(tmp_path / "missing.pt"))
    with pytest.raises(DataError, match="missing.pt"):
        prior_from_config(bad)


def test_online_depth_net_update_runs_in_slam_and_leaves_shipped_net_alone(tiny_room, fast_cfg,
                                                                         tmp_path):
    import torch

    from neslam.data import open_dataset
    from neslam.nets import DepthCompletionNet
    from neslam.slam import NeSLAM

    ds = open_dataset(tiny_room, max_frames=5)
    cfg = fast_cfg("prior.kind=learned", "prior.online=true", "prior.online_lr=1e-3",
                   "prior.online_rays=256", "output.mesh=false", "output.n_renders=0")
    slam = NeSLAM(cfg)
    before = [p.detach().clone() for p in slam.depth_prior.net_prior.net.parameters()]
    m = slam.run(ds, tmp_path / "r")
    after = list(slam.depth_prior.net_prior.net.parameters())
    assert m["mapping"]["prior_online_updates"] >= 2 and m["mapping"]["prior_fallbacks"] == 0
    assert any(not torch.equal(a, b) for a, b in zip(after, before))
    shipped = DepthCompletionNet.from_pretrained()
    for a, b in zip(shipped.parameters(), before):
        torch.testing.assert_close(a, b)


def test_online_update_needs_the_learned_prior():
    import pytest

    from neslam.errors import ConfigError
    from neslam.slam.config import load_config

    with pytest.raises(ConfigError, match="prior.online"):
        load_config(None, ["prior.online=true"])
