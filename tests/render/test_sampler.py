import pytest
import torch

from neslam.errors import ShapeError
from neslam.render import sample_along_rays


def _rays(n=256):
    near = torch.full((n,), 0.1)
    far = torch.full((n,), 6.0)
    return near, far


def test_shapes_sorted_and_within_bounds():
    near, far = _rays()
    d = torch.rand(256) * 7  # some priors beyond far get clamped
    t = sample_along_rays(near, far, 32, 16, d, torch.full((256,), 0.3),
                          generator=torch.Generator().manual_seed(0))
    assert t.shape == (256, 48)
    assert torch.all(t[:, 1:] >= t[:, :-1])
    assert torch.all(t >= near[:, None]) and torch.all(t <= far[:, None])


def test_deterministic_given_generator():
    near, far = _rays()
    d, s = torch.full((256,), 2.0), torch.full((256,), 0.1)
    a = sample_along_rays(near, far, prior_depth=d, prior_std=s,
                          generator=torch.Generator().manual_seed(3))
    b = sample_along_rays(near, far, prior_depth=d, prior_std=s,
                          generator=torch.Generator().manual_seed(3))
    c = sample_along_rays(near, far, prior_depth=d, prior_std=s,
                          generator=torch.Generator().manual_seed(4))
    assert torch.equal(a, b) and not torch.equal(a, c)
    fixed = sample_along_rays(near, far, prior_depth=d, prior_std=s, perturb=False)
    assert torch.equal(fixed, sample_along_rays(near, far, prior_depth=d, prior_std=s,
                                                perturb=False))


def test_surface_samples_follow_prior():
    n = 4000
    near, far = _rays(n)
    d = torch.rand(n) * 3 + 1.5
    s = torch.rand(n) * 0.05 + 0.02
    t = sample_along_rays(near, far, 0, 16, d, s, generator=torch.Generator().manual_seed(0))
    z = (t - d[:, None]) / s[:, None]  # standardised: should be N(0, 1)
    assert abs(float(z.mean())) < 0.03
    assert abs(float(z.std()) - 1.0) < 0.03


def test_stratified_part_covers_each_bin():
    near, far = _rays(64)
    t = sample_along_rays(near, far, 32, 0, generator=torch.Generator().manual_seed(0))
    edges = torch.linspace(0.1, 6.0, 33)
    bins = torch.bucketize(t, edges) - 1
    assert torch.equal(bins, torch.arange(32).expand(64, 32))


def test_invalid_prior_gets_stratified_or_rendered_samples():
    n = 512
    near, far = _rays(n)
    d = torch.full((n,), 3.0)
    d[::2] = 0.0
    d[1::4] = float("nan")
    s = torch.full((n,), 0.01)
    g = torch.Generator().manual_seed(0)
    t = sample_along_rays(near, far, 32, 16, d, s, generator=g)
    bad = ~(d > 0)
    # No prior: 48 stratified samples, one per bin.
    edges = torch.linspace(0.1, 6.0, 49)
    bins = torch.bucketize(t[bad], edges) - 1
    assert torch.equal(bins, torch.arange(48).expand(int(bad.sum()), 48))
    # Valid prior: 16 samples within a few std of D.
    assert ((t[~bad] - 3.0).abs() < 0.06).sum(-1).min() >= 16
    # Rendered prior fallback for the invalid rays.
    rd = torch.full((n,), 5.0)
    t2 = sample_along_rays(near, far, 32, 16, d, s, generator=g, rendered_depth=rd,
                           rendered_std=torch.full((n,), 0.02))
    assert ((t2[bad] - 5.0).abs() < 0.12).sum(-1).min() >= 16
    assert ((t2[~bad] - 3.0).abs() < 0.06).sum(-1).min() >= 16


def test_bad_input_raises():
    near, far = _rays(8)
    with pytest.raises(ShapeError):
        sample_along_rays(far, near)
    with pytest.raises(ShapeError):
        sample_along_rays(near, far, prior_depth=torch.ones(5))
    with pytest.raises(ShapeError):
        sample_along_rays(0.1, 2.0)
