"""Training data (noise, crops, augmentation), the error summary, and a tiny training run."""

import argparse

import numpy as np
import pytest

from neslam.errors import ConfigError
from neslam.nets.depth_completion import DepthCompletionNet
from neslam.nets.depth_data import completion_errors, make_sample, summarize_errors
from neslam.nets.train_depth import add_arguments, train


def _clean(H=48, W=64):
    yy, xx = np.mgrid[:H, :W]
    return (1.5 + 0.01 * xx + 0.005 * yy).astype(np.float32)


def test_make_sample_is_seeded_and_crops():
    color = np.random.default_rng(0).random((48, 64, 3), dtype=np.float32)
    clean = _clean()
    a = make_sample(color, clean, np.random.default_rng(7), crop=(32, 24))
    b = make_sample(color, clean, np.random.default_rng(7), crop=(32, 24))
    c = make_sample(color, clean, np.random.default_rng(8), crop=(32, 24))
    for x, y in zip(a, b):
        assert np.array_equal(x, y)
    assert not np.array_equal(a[1], c[1])
    col, noisy, gt = a
    assert col.shape == (24, 32, 3) and noisy.shape == gt.shape == (24, 32)
    assert 0 <= col.min() and col.max() <= 1
    m = noisy > 0
    assert 0.3 < m.mean() < 1.0  # some pixels dropped, most kept
    assert 0 < np.abs(noisy - gt)[m].mean() < 0.05  # noisy, at the sensor model's scale


def test_completion_errors_match_direct_computation():
    rng = np.random.default_rng(2)
    clean = _clean()
    noisy = clean + rng.normal(0, 0.01, clean.shape).astype(np.float32)
    noisy[rng.random(clean.shape) < 0.3] = 0
    pred = clean + rng.normal(0, 0.004, clean.shape).astype(np.float32)
    std = np.full(clean.shape, 0.004, np.float32)
    s = summarize_errors([completion_errors(pred, std, noisy, clean)] * 2)
    v, h = noisy > 0, noisy == 0
    assert s["mae_valid_cm"] == pytest.approx(100 * np.abs(pred - clean)[v].mean(), rel=1e-5)
    assert s["raw_mae_valid_cm"] == pytest.approx(100 * np.abs(noisy - clean)[v].mean(), rel=1e-5)
    assert s["rmse_missing_cm"] == pytest.approx(
        100 * np.sqrt(((pred - clean)[h] ** 2).mean()), rel=1e-5)
    assert s["frac_within_1s"] == pytest.approx((np.abs(pred - clean) < std).mean())
    assert 0.6 < s["frac_within_1s"] < 0.76  # a true Gaussian std gives ~68 %


def _args(tmp_path, *extra):
    p = argparse.ArgumentParser()
    add_arguments(p)
    return p.parse_args(["--out", str(tmp_path / "w.pt"), "--cache", str(tmp_path / "cache"),
                         "--train-scenes", "1", "--val-scenes", "1", "--views", "2",
                         "--iters", "2", "--batch", "2", "--crop", "48x32", "--iterations", "1",
                         "--val-every", "1", *extra])


def test_tiny_training_run_writes_loadable_weights(tmp_path):
    meta = train(_args(tmp_path))
    assert meta["iters_done"] == 2 and len(meta["history"]) == 2
    assert np.isfinite(meta["validation"]["mae_valid_cm"])
    net = DepthCompletionNet.from_pretrained(tmp_path / "w.pt")
    assert net.cfg.iterations == 1 and net.meta["val_seeds"][0] > net.meta["train_seeds"][1]
    assert not list(tmp_path.glob("*.tmp"))
    assert list((tmp_path / "cache").glob("*.npz"))  # frames cached for the next run


@pytest.mark.parametrize("bad", [["--crop", "8x8"], ["--crop", "abc"], ["--lr", "-1"],
                                 ["--batch", "0"], ["--missing-weight", "-1"],
                                 ["--real-frac", "1.5"], ["--real-val-frac", "1"]])
def test_bad_training_arguments(tmp_path, bad):
    with pytest.raises(ConfigError):
        train(_args(tmp_path, *bad))
    assert not (tmp_path / "w.pt").exists()


def test_training_on_a_recording_with_poses_uses_its_pseudo_gt(tmp_path, synth_small):
    meta = train(_args(tmp_path, "--real", str(synth_small), "--real-frac", "1",
                       "--pgt-cache", str(tmp_path / "pgt")))
    # 20 frames: the last 15 % (3) validate, the first 17 train
    assert (meta["real_train_frames"], meta["real_val_frames"]) == (17, 3)
    assert all(np.isfinite(h["real_mae_valid_cm"]) for h in meta["history"])
    assert list((tmp_path / "pgt").glob("pgt_*.npz"))


def test_real_sample_adds_no_noise_and_keeps_the_target():
    from neslam.nets.depth_data import make_real_sample

    rng = np.random.default_rng(0)
    color = rng.random((24, 32, 3)).astype(np.float16)
    raw = rng.uniform(1, 2, (24, 32)).astype(np.float32)
    raw[0, 0], raw[0, 1] = np.nan, -1.0
    target = raw + 0.01
    c, d, t = make_real_sample(color, raw, target, rng, None, augment=False)
    assert c.dtype == np.float32 and d[0, 0] == 0 and d[0, 1] == 0
    np.testing.assert_array_equal(d[1:], raw[1:])
    np.testing.assert_array_equal(t, target)
    c, d, t = make_real_sample(color, raw, target, rng, (16, 8))
    assert d.shape == t.shape == (8, 16) and c.shape == (8, 16, 3)
    ok = d > 0
    np.testing.assert_allclose(t[ok] - d[ok], 0.01, atol=1e-6)  # crop/flip moved both alike


def test_fit_std_scale_makes_normalised_errors_unit():
    import torch

    from neslam.nets.depth_completion import DepthNetConfig
    from neslam.nets.train_depth import fit_std_scale

    torch.manual_seed(0)
    net = DepthCompletionNet(DepthNetConfig(iterations=1)).eval()
    rng = np.random.default_rng(4)
    color = rng.random((48, 64, 3), dtype=np.float32)
    samples = [make_sample(color, _clean(), rng, None, False) for _ in range(2)]
    c = fit_std_scale(net, samples)
    assert c > 0 and abs(c - 1) > 1e-3  # the untrained S is far from calibrated
    net.cfg.std_scale = c
    c2 = fit_std_scale(net, samples)  # already calibrated: nothing left to fix
    assert c2 == pytest.approx(1.0, abs=0.05)


def test_coverage_scale_recovers_a_gaussian_std_and_weighs_groups_alike():
    from neslam.nets.train_depth import coverage_scale

    rng = np.random.default_rng(0)
    # |e| / S of a Gaussian whose true std is 2.5 S: c = 2.5 meets 68 % and 95 % at once
    assert coverage_scale([np.abs(rng.normal(0, 2.5, 200_000))]) == pytest.approx(2.5, rel=0.01)
    # two groups at 1 and 3: a compromise between them, the same whatever their sizes
    from scipy.stats import halfnorm

    q = halfnorm.ppf((np.arange(100_000) + 0.5) / 100_000)  # exact |N(0, 1)| quantiles
    c = coverage_scale([q, 3 * q])
    assert 1.0 < c < 3.0
    assert coverage_scale([q[::20], 3 * q]) == pytest.approx(c, rel=0.01)
    lap = np.abs(rng.laplace(0, 1, 200_000))  # heavier tails: 68 / 95 cannot both be met
    c = coverage_scale([lap])
    within1, within2 = np.mean(lap < c), np.mean(lap < 2 * c)
    assert within1 > 0.68 and within2 < 0.95
    assert coverage_scale([]) == 1.0


def test_recalibrating_needs_init_weights():
    from neslam.nets.train_depth import _check

    args = argparse.Namespace(train_scenes=1, val_scenes=1, views=2, batch=1, threads=1,
                              iters=0, init=None, lr=1e-3, missing_weight=0.0, real_frac=0.5,
                              real_val_frac=0.15, time_limit=1.0)
    with pytest.raises(ConfigError, match="iters"):
        _check(args)
    args.init = "weights.pt"
    _check(args)  # iters 0 with --init: calibrate those weights only


def test_completion_loss_missing_weight_adds_the_hole_nll():
    import torch

    from neslam.nets.depth_completion import gaussian_nll
    from neslam.nets.train_depth import completion_loss

    g = torch.Generator().manual_seed(0)
    clean = 1.0 + torch.rand(2, 1, 12, 16, generator=g)
    noisy = clean.clone()
    noisy[:, :, :4] = 0.0  # the top rows are holes in the input
    out = {k: clean + 0.05 * torch.randn(clean.shape, generator=g)
           for k in ("depth", "depth_init")}
    out.update({k: 0.02 + 0.05 * torch.rand(clean.shape, generator=g)
                for k in ("std", "std_init")})
    plain = gaussian_nll(out["depth"], out["std"], clean) + 0.5 * gaussian_nll(
        out["depth_init"], out["std_init"], clean)
    assert float(completion_loss(out, noisy, clean)) == pytest.approx(float(plain))
    hole = noisy <= 0
    expected = plain + 2.0 * (gaussian_nll(out["depth"], out["std"], clean, hole)
                              + 0.5 * gaussian_nll(out["depth_init"], out["std_init"], clean,
                                                   hole))
    assert float(completion_loss(out, noisy, clean, 2.0)) == pytest.approx(float(expected))
    # with no hole in the input the weight changes nothing
    assert float(completion_loss(out, clean, clean, 2.0)) == pytest.approx(float(plain))


def test_completion_loss_l1_term_is_the_depth_error_in_cm():
    import torch

    from neslam.nets.train_depth import completion_loss

    g = torch.Generator().manual_seed(1)
    clean = 1.0 + torch.rand(1, 1, 10, 12, generator=g)
    clean[0, 0, 0, :3] = 0.0  # pixels without a target count nowhere
    noisy = clean.clone()
    noisy[:, :, 5:] = 0.0
    out = {k: clean + 0.05 * torch.randn(clean.shape, generator=g)
           for k in ("depth", "depth_init")}
    out.update({k: torch.full(clean.shape, 0.03) for k in ("std", "std_init")})
    has = clean > 0
    hole = has & (noisy <= 0)

    def l1(d, m):  # brute force: mean absolute error in cm over the pixels of m
        return 100 * float(sum(abs(float(d[i]) - float(clean[i])) for i in zip(*m.nonzero(
            as_tuple=True)))) / int(m.sum())

    extra = sum(w * (l1(out[k], has) + 3.0 * l1(out[k], hole))
                for k, w in (("depth", 1.0), ("depth_init", 0.5)))
    got = float(completion_loss(out, noisy, clean, 3.0, 0.7)) - float(
        completion_loss(out, noisy, clean, 3.0))
    assert got == pytest.approx(0.7 * extra, rel=1e-4)
    loss = completion_loss(out | {"depth": out["depth"].requires_grad_()}, noisy, clean, 0, 1.0)
    loss.backward()  # the term trains D where the NLL's pull fades
    assert (out["depth"].grad[has] != 0).all() and (out["depth"].grad[~has] == 0).all()
