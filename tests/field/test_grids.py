import numpy as np
import torch

from neslam.field.grids import FeatureGrid, lattice_range, trilinear


def brute_trilinear(vol: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Textbook trilinear interpolation of (C, Dz, Dy, Dx) at vertex coords (x, y, z)."""
    C, Dz, Dy, Dx = vol.shape
    out = np.zeros((len(u), C))
    for n, (x, y, z) in enumerate(u):
        x0, y0, z0 = (min(int(np.floor(a)), d - 2) for a, d in ((x, Dx), (y, Dy), (z, Dz)))
        fx, fy, fz = x - x0, y - y0, z - z0
        for dz in (0, 1):
            for dy in (0, 1):
                for dx in (0, 1):
                    w = (fx if dx else 1 - fx) * (fy if dy else 1 - fy) * (fz if dz else 1 - fz)
                    out[n] += w * vol[:, z0 + dz, y0 + dy, x0 + dx]
    return out


def test_trilinear_matches_brute_force():
    vol = torch.randn(1, 3, 4, 5, 6, dtype=torch.float64)
    u = torch.rand(50, 3, dtype=torch.float64) * torch.tensor([5.0, 4.0, 3.0], dtype=torch.float64)
    u[0] = torch.tensor([0.0, 0.0, 0.0])
    u[1] = torch.tensor([5.0, 4.0, 3.0])  # last vertex exactly
    got = trilinear(vol, u).numpy()
    ref = brute_trilinear(vol[0].numpy(), u.numpy())
    np.testing.assert_allclose(got, ref, atol=1e-10)


def test_grid_vertices_lie_on_world_lattice():
    bounds = torch.tensor([[-0.7, 0.1, 0.0], [1.3, 0.9, 0.5]])
    g = FeatureGrid(0.25, 2, bounds)
    assert torch.all(g.origin <= bounds[0] + 1e-6)
    assert torch.all(g.extent_max >= bounds[1] - 1e-6)
    ratio = g.origin / 0.25
    assert torch.allclose(ratio, ratio.round(), atol=1e-5)
    # A feature stored at a vertex is returned exactly at that world point.
    with torch.no_grad():
        g.feat[0, :, 1, 2, 3] = torch.tensor([5.0, -7.0])
    x = g.origin + torch.tensor([3, 2, 1]) * 0.25
    assert torch.allclose(g(x[None])[0], torch.tensor([5.0, -7.0]), atol=1e-5)


def test_lattice_range_has_two_vertices_minimum():
    i0, dims = lattice_range(torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]), 1.0)
    assert dims == [2, 2, 2] and i0 == [0, 0, 0]


def test_reallocation_preserves_features_at_old_points():
    bounds = torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    g = FeatureGrid(0.16, 4, bounds, init_std=1.0, generator=torch.Generator().manual_seed(1))
    x = torch.rand(200, 3)
    before = g(x).detach().clone()
    old_param = g.feat
    grown = torch.tensor([[-1.3, -0.2, 0.0], [1.0, 2.7, 1.0]])
    assert g.reallocate(grown)
    assert g.feat is not old_param
    assert torch.all(g.origin <= grown[0] + 1e-6) and torch.all(g.extent_max >= grown[1] - 1e-6)
    after = g(x).detach()
    # Only float rounding of the shifted vertex coordinates differs.
    torch.testing.assert_close(after, before, atol=2e-5, rtol=0)
    # Already covered: nothing changes.
    assert not g.reallocate(bounds)
