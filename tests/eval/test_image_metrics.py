"""Depth L1 and PSNR against hand formulas, on numpy and torch inputs."""

import numpy as np
import pytest
import torch

from neslam.errors import DataError, ShapeError
from neslam.eval.image import depth_l1_cm, psnr


def test_depth_l1_ignores_missing_and_non_finite():
    rng = np.random.default_rng(0)
    ref = rng.uniform(0.5, 4.0, size=(24, 32)).astype(np.float32)
    ref[:5] = 0.0  # missing depth
    pred = ref + rng.normal(scale=0.03, size=ref.shape).astype(np.float32)
    pred[10, 10] = np.nan
    valid = ref > 0
    valid[10, 10] = False
    expected = np.abs(pred[valid].astype(np.float64) - ref[valid]).mean() * 100
    assert depth_l1_cm(pred, ref) == pytest.approx(expected, rel=1e-9)
    assert depth_l1_cm(torch.from_numpy(pred), torch.from_numpy(ref)) == pytest.approx(expected)
    mask = np.zeros_like(valid)
    mask[12:, :16] = True
    exp_m = np.abs(pred[valid & mask].astype(np.float64) - ref[valid & mask]).mean() * 100
    assert depth_l1_cm(pred, ref, mask=mask) == pytest.approx(exp_m, rel=1e-9)


def test_depth_l1_bad_input():
    with pytest.raises(ShapeError):
        depth_l1_cm(np.ones((4, 4)), np.ones((4, 5)))
    with pytest.raises(ShapeError):
        depth_l1_cm(np.ones((4, 4)), np.ones((4, 4)), mask=np.ones((2, 2), bool))
    with pytest.raises(DataError, match="no pixel"):
        depth_l1_cm(np.ones((4, 4)), np.zeros((4, 4)))


def hand_psnr(a, b, max_val=1.0):
    return 10 * np.log10(max_val**2 / np.mean((np.asarray(a, np.float64) - b) ** 2))


@pytest.mark.parametrize("shape", [(20, 30), (20, 30, 3), (2, 3, 20, 30)])
def test_psnr_hand_formula(shape):
    rng = np.random.default_rng(1)
    ref = rng.uniform(size=shape)
    pred = np.clip(ref + rng.normal(scale=0.05, size=shape), 0, 1)
    expected = hand_psnr(pred, ref)
    assert psnr(pred, ref) == pytest.approx(expected, rel=1e-9)
    assert psnr(torch.from_numpy(pred).float(), torch.from_numpy(ref).float()) == pytest.approx(
        expected, rel=1e-5)
    assert psnr(pred * 255, ref * 255, max_val=255.0) == pytest.approx(expected, rel=1e-9)


def test_psnr_identical_and_bad_input():
    img = np.random.default_rng(2).uniform(size=(8, 8, 3))
    assert psnr(img, img) == float("inf")
    with pytest.raises(ShapeError):
        psnr(img, img[:, :, :1])
    with pytest.raises(ShapeError):
        psnr(np.full((8, 8), np.nan), np.zeros((8, 8)))
    with pytest.raises(ShapeError):
        psnr(np.zeros((2, 2, 2, 2, 2)), np.zeros((2, 2, 2, 2, 2)))
