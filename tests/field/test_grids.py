import contextlib

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from neslam.field.grids import FeatureGrid, lattice_range, trilinear, twice_differentiable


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


def grid_sample_trilinear(vol: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    """PyTorch's own border-padded trilinear lookup, the reference for values and gradients."""
    dz, dy, dx = vol.shape[-3:]
    g = (2.0 * u / u.new_tensor([dx - 1, dy - 1, dz - 1]) - 1.0).view(1, -1, 1, 1, 3)
    out = F.grid_sample(vol, g, mode="bilinear", padding_mode="border", align_corners=True)
    return out.view(vol.shape[1], -1).t()


@pytest.mark.parametrize("second_order", [False, True])
def test_trilinear_matches_grid_sample_values_and_gradients(second_order):
    torch.manual_seed(0)
    vol = torch.randn(1, 4, 5, 6, 7, dtype=torch.float64, requires_grad=True)
    # inside, and outside on every side (border padding: constant value, zero gradient)
    u = torch.rand(300, 3, dtype=torch.float64) * 9.0 - 1.5
    u.requires_grad_(True)
    with twice_differentiable() if second_order else contextlib.nullcontext():
        got = trilinear(vol, u)
    ref = grid_sample_trilinear(vol, u)
    torch.testing.assert_close(got, ref, atol=1e-12, rtol=0)
    w = torch.randn_like(got)
    g_got = torch.autograd.grad((got * w).sum(), [vol, u])
    g_ref = torch.autograd.grad((ref * w).sum(), [vol, u])
    for a, b in zip(g_got, g_ref):
        torch.testing.assert_close(a, b, atol=1e-10, rtol=0)


def test_trilinear_gradcheck_first_and_second_order():
    # the Eikonal term differentiates the SDF's spatial gradient again (w.r.t. the grid)
    torch.manual_seed(1)
    vol = torch.randn(1, 2, 3, 4, 5, dtype=torch.float64, requires_grad=True)
    u = (torch.rand(6, 3, dtype=torch.float64) * torch.tensor([4.0, 3.0, 2.0], dtype=torch.float64)
         ).requires_grad_(True)
    assert torch.autograd.gradcheck(trilinear, (vol, u))
    with twice_differentiable():
        assert torch.autograd.gradgradcheck(trilinear, (vol, u))


def test_twice_differentiable_is_scoped_to_its_thread_and_block():
    import threading

    import neslam.field.grids as grids

    seen = []
    with twice_differentiable():
        t = threading.Thread(target=lambda: seen.append(getattr(grids._STATE, "second_order",
                                                                False)))
        t.start()
        t.join()
        inside = grids._STATE.second_order
    assert inside and seen == [False] and not grids._STATE.second_order


def test_trilinear_rejects_bad_query_shape():
    with pytest.raises(Exception, match=r"\(N, 3\)"):
        trilinear(torch.zeros(1, 2, 3, 3, 3), torch.zeros(4, 2))


def test_grid_vertices_lie_on_world_lattice():
    bounds = torch.tensor([[-0.7, 0.1, 0.0], [1.3, 0.9, 0.5]])
    g = FeatureGrid(0.25, 2, bounds)
    assert torch.all(g.origin <= bounds[0] + 1e-6)
    assert torch.all(g.extent_max >= bounds[1] - 1e-6)
    ratio = g.origin / 0.25
    assert torch.allclose(ratio, ratio.round(), atol=1e-5)
    # A feature stored at a vertex is returned exactly at that world point.
    with torch.no_grad():
        g.feat[1, 2, 3, :] = torch.tensor([5.0, -7.0])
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


def test_feature_grid_reads_its_channel_last_volume_like_grid_sample():
    bounds = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.6, 0.9]])
    g = FeatureGrid(0.2, 3, bounds, init_std=1.0, generator=torch.Generator().manual_seed(2))
    dx, dy, dz = g.dims
    assert g.feat.shape == (dz, dy, dx, 3) and g.feat.is_contiguous()
    x = torch.rand(200, 3) * (g.extent_max - g.origin) + g.origin
    got = g(x)
    ref = grid_sample_trilinear(g.feat.permute(3, 0, 1, 2)[None], g.vertex_coords(x))
    torch.testing.assert_close(got, ref, atol=1e-5, rtol=0)
    w = torch.randn_like(got)
    (ga,) = torch.autograd.grad((got * w).sum(), g.feat)
    (gb,) = torch.autograd.grad((ref * w).sum(), g.feat)
    torch.testing.assert_close(ga, gb, atol=1e-5, rtol=0)
