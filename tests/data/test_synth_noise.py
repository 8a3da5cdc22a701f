"""Depth noise model: statistics against the Kinect formula, drop masks, presets."""

import numpy as np
import pytest

from neslam.data.synth.noise import (
    NOISE_PRESETS,
    NoiseParams,
    add_depth_noise,
    discontinuity_mask,
    kinect_std,
    noise_params,
)
from neslam.errors import ConfigError, ShapeError

GAUSS_ONLY = NoiseParams(missing_frac=0.0, n_holes=0.0, edge_drop=0.0, grazing_drop=0.0)


@pytest.mark.parametrize("z", [0.6, 1.5, 3.0, 5.0])
@pytest.mark.parametrize("scale", [1.0, 2.5])
def test_noise_std_matches_kinect_formula(z, scale):
    clean = np.full((200, 200), z)
    p = NoiseParams(**{**GAUSS_ONLY.to_dict(), "noise_scale": scale})
    noisy = add_depth_noise(clean, np.random.default_rng(1), p)
    err = noisy.astype(np.float64) - z
    expected = scale * (0.0012 + 0.0019 * (z - 0.4) ** 2)
    # 40k samples: the sample std is within ~0.4% of the truth; float32 storage adds ~1e-7.
    assert abs(err.std() / expected - 1) < 0.03
    assert abs(err.mean()) < 4 * expected / 200
    assert np.isclose(kinect_std(np.array(z), scale), expected)


def test_missing_fraction_close_to_param():
    clean = np.full((240, 320), 2.0)
    for frac in (0.01, 0.05, 0.2):
        p = NoiseParams(**{**GAUSS_ONLY.to_dict(), "missing_frac": frac})
        got = (add_depth_noise(clean, np.random.default_rng(2), p) == 0).mean()
        sigma = np.sqrt(frac * (1 - frac) / clean.size)
        assert abs(got - frac) < 5 * sigma


def test_holes_add_missing_blobs():
    clean = np.full((240, 320), 2.0)
    p = NoiseParams(**{**GAUSS_ONLY.to_dict(), "n_holes": 6.0})
    fracs = [(add_depth_noise(clean, np.random.default_rng(s), p) == 0).mean() for s in range(8)]
    assert np.mean(fracs) > 0.005
    # Holes are blobs: a dropped pixel's neighbour is usually dropped too (unlike i.i.d.).
    miss = add_depth_noise(clean, np.random.default_rng(int(np.argmax(fracs))), p) == 0
    assert (miss[:, 1:] & miss[:, :-1]).sum() > 0.8 * miss[:, 1:].sum()


def test_discontinuities_are_dropped():
    clean = np.full((60, 80), 1.0)
    clean[:, 40:] = 3.0  # a depth step at column 40
    edge = discontinuity_mask(clean, 0.05)
    assert edge[:, 39].all() and edge[:, 40].all() and not edge[:, :38].any()
    p = NoiseParams(**{**GAUSS_ONLY.to_dict(), "edge_drop": 1.0, "edge_dilate": 1})
    noisy = add_depth_noise(clean, np.random.default_rng(0), p)
    assert (noisy[:, 38:42] == 0).all()
    assert (noisy[:, :37] > 0).all() and (noisy[:, 43:] > 0).all()


def test_grazing_surfaces_lose_pixels():
    # A floor seen at a grazing angle: depth grows fast from row to row.
    rows = np.linspace(1.0, 6.0, 120)[:, None]
    steep = np.repeat(rows, 160, 1)
    flat = np.full_like(steep, 2.0)
    p = NoiseParams(**{**GAUSS_ONLY.to_dict(), "grazing_drop": 0.5, "grazing_slope": 0.01})
    slope = np.abs(np.gradient(steep, axis=0)) / steep
    expected = 0.5 * (slope > 0.01).mean()
    got = (add_depth_noise(steep, np.random.default_rng(0), p) == 0).mean()
    assert expected > 0.1 and abs(got - expected) < 0.02
    assert (add_depth_noise(flat, np.random.default_rng(0), p) > 0).all()


def test_range_limits_and_input_holes():
    clean = np.full((20, 20), 2.0)
    clean[:5] = 9.0
    clean[5:8] = 0.0
    noisy = add_depth_noise(clean, np.random.default_rng(0), NOISE_PRESETS["none"])
    assert (noisy[:8] == 0).all()
    assert np.array_equal(noisy[8:], clean[8:].astype(np.float32))


def test_presets_order_and_determinism():
    rng_clean = np.random.default_rng(5)
    # 20 px blocks of constant depth: flat patches separated by edges.
    clean = np.kron(1.0 + 2.0 * rng_clean.random((6, 8)), np.ones((20, 20)))
    out = {k: add_depth_noise(clean, np.random.default_rng(3), noise_params(k))
           for k in NOISE_PRESETS}
    miss = {k: (v == 0).mean() for k, v in out.items()}
    assert miss["none"] == 0.0 and miss["default"] < miss["heavy"]
    again = add_depth_noise(clean, np.random.default_rng(3), noise_params("default"))
    assert np.array_equal(out["default"], again)
    assert noise_params("heavy", 2.0).noise_scale == 2.0 * NOISE_PRESETS["heavy"].noise_scale


def test_bad_inputs():
    with pytest.raises(ConfigError, match="noise"):
        noise_params("loud")
    with pytest.raises(ConfigError, match="noise_scale"):
        noise_params("default", -1.0)
    with pytest.raises(ConfigError, match="noise_scale"):
        noise_params("default", float("nan"))
    with pytest.raises(ShapeError):
        add_depth_noise(np.ones((2, 3, 4)), np.random.default_rng(0))
    with pytest.raises(ShapeError):
        add_depth_noise(np.full((4, 4), np.nan), np.random.default_rng(0))
