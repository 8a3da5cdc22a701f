"""NLSPN propagation and the ACSPF context module."""

import pytest
import torch

from neslam.errors import ShapeError
from neslam.nets.acspf import ACSPF
from neslam.nets.nlspn import (
    NLSPN,
    gated_affinity,
    neighbour_offsets,
    propagate,
    sample_at_offsets,
)


def _ring(B, H, W, k=8):
    return neighbour_offsets(k).view(1, k, 2, 1, 1).expand(B, k, 2, H, W).contiguous()


def test_integer_offsets_match_roll():
    x = torch.randn(2, 3, 9, 11)
    off = _ring(2, 9, 11)
    s = sample_at_offsets(x, off)
    for k, (dx, dy) in enumerate(neighbour_offsets(8).long().tolist()):
        ref = torch.roll(x, shifts=(-dy, -dx), dims=(2, 3))
        # interior only: roll wraps around where the sampler clamps to the border
        torch.testing.assert_close(s[:, :, k, 1:-1, 1:-1], ref[:, :, 1:-1, 1:-1])


def test_zero_iterations_and_identity_affinity_are_noops():
    d = torch.rand(1, 2, 8, 10) + 0.5
    off = _ring(1, 8, 10)
    w = gated_affinity(torch.randn(1, 9, 8, 10), torch.rand(1, 1, 8, 10), off)
    assert torch.equal(propagate(d, w, off, 0), d)
    logits = torch.full((1, 9, 8, 10), -1e4)  # every neighbour weight underflows to 0
    w_id = gated_affinity(logits, torch.ones(1, 1, 8, 10), off)
    torch.testing.assert_close(propagate(d, w_id, off, 5), d)


def test_weights_are_convex():
    off = _ring(2, 6, 7) + 0.3 * torch.randn(2, 8, 2, 6, 7)
    w = gated_affinity(3 * torch.randn(2, 9, 6, 7), torch.rand(2, 1, 6, 7), off)
    assert (w >= -1e-6).all()
    torch.testing.assert_close(w.sum(1), torch.ones(2, 6, 7))


def test_propagation_fills_a_hole_from_neighbours():
    d = torch.full((1, 1, 7, 7), 2.0)
    d[..., 3, 3] = 0.0
    conf = torch.ones(1, 1, 7, 7)
    conf[..., 3, 3] = 0.0  # the hole is not trusted, its neighbours are
    off = _ring(1, 7, 7)
    w = gated_affinity(torch.zeros(1, 9, 7, 7), conf, off)
    out = propagate(d, w, off, 1)
    assert out[0, 0, 3, 3].item() == pytest.approx(2.0, abs=1e-5)


def test_confidence_gating_stops_an_outlier_spreading():
    d = torch.full((1, 1, 9, 9), 1.0)
    d[..., 4, 4] = 5.0
    off = _ring(1, 9, 9)
    logits = torch.zeros(1, 9, 9, 9)
    trusted = torch.ones(1, 1, 9, 9)
    gated = trusted.clone()
    gated[..., 4, 4] = 0.0
    spread = propagate(d, gated_affinity(logits, trusted, off), off, 3)
    kept = propagate(d, gated_affinity(logits, gated, off), off, 3)
    neighbours = torch.ones(9, 9, dtype=torch.bool)
    neighbours[4, 4] = False
    # without gating the outlier leaks into its ring; with gating nothing moves off 1.0
    assert (spread[0, 0][neighbours] - 1.0).abs().max() > 0.1
    torch.testing.assert_close(kept[0, 0][neighbours], torch.ones(80))
    assert kept[0, 0, 4, 4].item() == pytest.approx(1.0, abs=1e-5)  # and it is repaired


def test_anchor_pins_measured_pixels():
    nl = NLSPN(8, iterations=4)
    H = W = 8
    d0, s0 = torch.rand(1, 1, H, W) + 1, torch.rand(1, 1, H, W) + 0.1
    meas = torch.zeros(1, 1, H, W)
    meas[..., 2, 5] = 3.0
    out_d, out_s = nl(d0, s0, torch.zeros(1, 9, H, W), torch.zeros(1, 16, H, W),
                      torch.ones(1, 1, H, W), measured=meas, anchor_weight=torch.ones(1, 1, H, W))
    assert out_d[0, 0, 2, 5].item() == pytest.approx(3.0)
    assert (out_s > 0).all() and (out_s <= s0.max() + 1e-6).all()


def test_bad_shapes_raise():
    with pytest.raises(ShapeError):
        neighbour_offsets(6)
    with pytest.raises(ShapeError):
        sample_at_offsets(torch.rand(1, 1, 4, 4), torch.zeros(1, 8, 2, 5, 4))
    with pytest.raises(ShapeError):
        gated_affinity(torch.zeros(1, 9, 4, 4), torch.ones(1, 1, 3, 4), _ring(1, 4, 4))


@pytest.mark.parametrize("hw", [(1, 1), (3, 5), (10, 8)])
def test_acspf_keeps_shape(hw):
    m = ACSPF(16).eval()
    x = torch.randn(2, 16, *hw)
    y = m(x)
    assert y.shape == x.shape and torch.isfinite(y).all()
