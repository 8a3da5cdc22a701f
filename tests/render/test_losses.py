import math

import pytest
import torch

from neslam.errors import ShapeError
from neslam.render.losses import (
    color_l1,
    depth_nll_loss,
    eikonal_loss,
    sdf_gradient,
    uncertainty_depth_loss,
)


def test_depth_nll_matches_per_pixel_formula_and_mask():
    g = torch.Generator().manual_seed(0)
    p = 200
    d = torch.rand(p, generator=g) * 3 + 0.5
    d[:20] = 0.0  # missing depth
    d[20:25] = float("nan")
    s = torch.rand(p, generator=g) * 0.05 + 0.01
    d_hat = d.nan_to_num(1.0) + torch.randn(p, generator=g) * 0.05
    var_hat = (torch.rand(p, generator=g) * 0.06) ** 2
    got = depth_nll_loss(d_hat, var_hat, d, s)
    total, n_valid, n_used = 0.0, 0, 0
    for i in range(p):
        di = float(d[i])
        if not (di > 0):
            continue
        n_valid += 1
        v = float(var_hat[i]) + 1e-6
        err = float(d_hat[i]) - di
        if abs(err) > float(s[i]) or math.sqrt(v) > float(s[i]):
            n_used += 1
            total += math.log(v) + err ** 2 / v
    assert 0 < n_used < n_valid  # the mask is exercised both ways
    assert abs(float(got) - total / n_valid) < 1e-4 * max(1.0, abs(total / n_valid))
    unmasked = depth_nll_loss(d_hat, var_hat, d, s, masked=False)
    assert not torch.isclose(unmasked, got)


def test_depth_nll_var_floor_bounds_the_nll_but_not_the_mask():
    d = torch.tensor([1.0, 1.0, 2.0])
    s = torch.tensor([0.02, 0.02, 0.02])
    d_hat = torch.tensor([1.01, 1.10, 2.0])  # within S / 10 cm off / exact
    var_hat = torch.tensor([1e-4, 1e-4, 0.01])  # S_hat 1 cm, 1 cm, 10 cm
    floor = 0.05 ** 2
    got = depth_nll_loss(d_hat, var_hat, d, s, var_floor=floor)
    # pixel 0 is inside the mask (|err| < S and S_hat < S); 1 and 2 count, 1 at the floor
    v1, v2 = floor, 0.01 + 1e-6
    want = (math.log(v1) + 0.1 ** 2 / v1 + math.log(v2)) / 3
    assert abs(float(got) - want) < 1e-4
    # flooring before the call lets the floor (5 cm > S) open the mask for pixel 0 too
    pre = depth_nll_loss(d_hat, var_hat.clamp_min(floor), d, s)
    assert abs(float(pre) - float(got) - (math.log(floor) + 0.01 ** 2 / floor) / 3) < 1e-3


def test_depth_nll_gradient_pulls_depth_to_target():
    d_hat = torch.tensor([2.0, 1.0], requires_grad=True)
    var = torch.tensor([0.01, 0.01], requires_grad=True)
    loss = depth_nll_loss(d_hat, var, torch.tensor([2.5, 0.5]), torch.tensor([0.05, 0.05]))
    loss.backward()
    assert d_hat.grad[0] < 0 and d_hat.grad[1] > 0
    # Within the prior's noise and sharper than it: no gradient (the paper's condition).
    d_hat = torch.tensor([2.0], requires_grad=True)
    depth_nll_loss(d_hat, torch.tensor([1e-4]), torch.tensor([2.01]),
                   torch.tensor([0.05])).backward()
    assert d_hat.grad.abs().sum() == 0


def test_uncertainty_depth_loss_formula():
    d = torch.tensor([1.0, 2.0, 0.0])
    dc, vc = torch.tensor([1.1, 1.8, 5.0]), torch.tensor([0.04, 0.01, 1.0])
    df, vf = torch.tensor([0.95, 2.0, 5.0]), torch.tensor([0.0025, 0.0001, 1.0])
    eps = 1e-3
    ref = (0.1 / (0.2 + eps) + 0.05 / (0.05 + eps) + 0.2 / (0.1 + eps) + 0.0) / 2
    got = uncertainty_depth_loss(d, dc, vc, df, vf, eps=eps)
    assert abs(float(got) - ref) < 1e-5
    vf = vf.clone().requires_grad_()
    df = df.clone().requires_grad_()
    uncertainty_depth_loss(d, dc, vc, df, vf).backward()
    assert df.grad.abs().sum() > 0
    assert vf.grad is None  # S is a weight, not a target
    vf2 = vf.detach().clone().requires_grad_()
    uncertainty_depth_loss(d, dc, vc, df, vf2, detach_std=False).backward()
    assert vf2.grad.abs().sum() > 0


def test_color_l1_and_mask():
    a, b = torch.zeros(4, 3), torch.ones(4, 3)
    b[0] = 0.0
    assert torch.isclose(color_l1(a, b), torch.tensor(0.75))
    assert torch.isclose(color_l1(a, b, torch.tensor([True, False, False, False])),
                         torch.tensor(0.0))
    with pytest.raises(ShapeError):
        color_l1(a, torch.ones(3, 3))


class AnalyticSphere:
    """Stub field with an exact (or scaled) sphere SDF."""

    def __init__(self, scale=1.0):
        self.scale = scale

    def sdf(self, x):
        return self.scale * ((x - torch.tensor([0.1, -0.2, 0.3])).norm(dim=-1) - 0.5)


def test_eikonal_of_exact_sdf_is_zero():
    x = torch.randn(500, 3)
    assert float(eikonal_loss(AnalyticSphere(), x).detach()) < 1e-10
    assert abs(float(eikonal_loss(AnalyticSphere(2.0), x).detach()) - 1.0) < 1e-5
    g = sdf_gradient(AnalyticSphere(), x)
    assert torch.allclose(g.norm(dim=-1), torch.ones(500), atol=1e-5)
