import numpy as np
import torch

from neslam.field.density import (
    density_to_alpha,
    effective_beta,
    laplace_cdf,
    sdf_to_density,
    termination_weights,
    weights_from_density,
)


def volsdf_reference(s: np.ndarray, beta: float) -> np.ndarray:
    """VolSDF: sigma = (1/beta) Psi_beta(-s), Psi the Laplace(0, beta) CDF."""
    x = -s
    psi = np.where(x <= 0, 0.5 * np.exp(x / beta), 1 - 0.5 * np.exp(-x / beta))
    return psi / beta


def test_density_matches_volsdf_formula():
    s = np.linspace(-0.5, 0.5, 201)
    for beta in (0.01, 0.1):
        got = sdf_to_density(torch.tensor(s), beta).numpy()
        np.testing.assert_allclose(got, volsdf_reference(s, beta), rtol=1e-12)
    # Surface: half the interior density; deep inside -> 1/beta; far outside -> 0.
    assert torch.isclose(sdf_to_density(torch.tensor(0.0), 0.1), torch.tensor(5.0))
    assert torch.isclose(sdf_to_density(torch.tensor(-5.0), 0.1), torch.tensor(10.0))
    assert sdf_to_density(torch.tensor(5.0), 0.1) < 1e-15


def test_density_monotone_in_negative_sdf():
    s = torch.linspace(-1, 1, 1001, dtype=torch.float64)
    sigma = sdf_to_density(s, 0.05)
    assert torch.all(sigma[1:] <= sigma[:-1])  # sdf increasing -> density non-increasing
    assert torch.all(torch.diff(sigma)[400:600] < 0)  # strictly near the surface


def test_laplace_cdf_is_a_cdf():
    s = torch.linspace(-3, 3, 601, dtype=torch.float64)
    p = laplace_cdf(s, 0.3)
    assert torch.all(torch.diff(p) > 0) and p[0] > 0 and p[-1] < 1
    assert torch.allclose(p + laplace_cdf(-s, 0.3), torch.ones_like(p))  # symmetry


def test_density_gradcheck():
    s = torch.linspace(-0.3, 0.3, 7, dtype=torch.float64).requires_grad_()
    beta = torch.tensor(0.07, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(sdf_to_density, (s, beta))


def test_weights_from_density_equals_alpha_compositing():
    sigma = torch.rand(4, 9, dtype=torch.float64) * 20
    deltas = torch.rand(4, 9, dtype=torch.float64) * 0.1
    w = weights_from_density(sigma, deltas)
    alpha = density_to_alpha(sigma, deltas).numpy()
    ref = np.zeros_like(alpha)
    for r in range(4):
        trans = 1.0
        for k in range(9):
            ref[r, k] = alpha[r, k] * trans
            trans *= 1 - alpha[r, k]
    np.testing.assert_allclose(w.numpy(), ref, atol=1e-12)
    np.testing.assert_allclose(termination_weights(torch.tensor(alpha)).numpy(), ref, atol=1e-8)
    assert torch.all(w.sum(-1) <= 1 + 1e-12)


def test_effective_beta_positive():
    assert effective_beta(torch.tensor(-0.5), 1e-3) > 0
    assert torch.isclose(effective_beta(torch.tensor(0.02), 1e-3), torch.tensor(0.021))
