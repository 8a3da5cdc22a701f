import numpy as np
import pytest
import torch

from neslam.field import FieldConfig, NeuralField
from neslam.field.hashgrid import HashGrid, hash_rows, level_voxels


def brute_lookup(grid: HashGrid, x: np.ndarray) -> np.ndarray:
    """Textbook trilinear blend of hashed vertex rows, one point, level and corner at a time."""
    feat = grid.feat.detach().double().numpy()
    T = grid.table_size
    out = []
    for p in x:
        row = []
        for lvl, v in enumerate(grid.voxels):
            u = p / v
            i0 = np.floor(u)
            f = u - i0
            acc = np.zeros(grid.features)
            for dx in (0, 1):
                for dy in (0, 1):
                    for dz in (0, 1):
                        i, j, k = (int(i0[0]) + dx, int(i0[1]) + dy, int(i0[2]) + dz)
                        h = (i * 1) ^ (j * 2654435761) ^ (k * 805459861)
                        r = lvl * T + h % T
                        w = ((f[0] if dx else 1 - f[0]) * (f[1] if dy else 1 - f[1])
                             * (f[2] if dz else 1 - f[2]))
                        acc += w * feat[r]
            row.append(acc)
        out.append(np.concatenate(row))
    return np.array(out)


def test_lookup_matches_a_brute_force_blend_of_hashed_rows():
    g = HashGrid(levels=3, features=2, log2_table=6, coarsest=0.5, finest=0.1, init_std=1.0,
                 generator=torch.Generator().manual_seed(0))
    x = (torch.rand(40, 3, generator=torch.Generator().manual_seed(1)) - 0.5) * 6
    got = g(x).detach().double().numpy()
    np.testing.assert_allclose(got, brute_lookup(g, x.double().numpy()), atol=1e-5)
    assert g(x).shape == (40, g.out_dim) == (40, 6)


def test_levels_rows_and_a_vertex_value():
    assert level_voxels(4, 0.16, 0.02) == pytest.approx([0.16, 0.08, 0.04, 0.02])
    ijk = torch.randint(-500, 500, (1000, 3))
    r = hash_rows(ijk, 2 ** 10)
    assert r.min() >= 0 and r.max() < 2 ** 10
    # at a vertex of every level the blend is exactly that vertex's row
    g = HashGrid(levels=2, features=3, log2_table=8, coarsest=0.2, finest=0.1, init_std=1.0)
    x = torch.tensor([[0.4, -0.2, 1.0]])
    rows = [lvl * g.table_size + int(hash_rows(torch.round(x / v).long(), g.table_size)[0])
            for lvl, v in enumerate(g.voxels)]
    torch.testing.assert_close(g(x)[0], torch.cat([g.feat[r] for r in rows]).detach())


def test_gradients_match_finite_differences():
    g = HashGrid(levels=2, features=2, log2_table=6, coarsest=0.3, finest=0.1, init_std=1.0,
                 generator=torch.Generator().manual_seed(3)).double()
    x = torch.rand(7, 3, dtype=torch.float64) + 0.013
    feat = g.feat.detach().clone().requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda f: torch.func.functional_call(g, {"feat": f}, (x,)), (feat,))
    assert torch.autograd.gradcheck(lambda p: g(p), (x.clone().requires_grad_(True),))


def _fit_stripes(cfg) -> float:
    field = NeuralField(cfg, torch.tensor([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]]))
    # stripes of 4 cm: far below the 16 cm dense colour grid, within the finest hash level
    g = torch.Generator().manual_seed(0)
    x = torch.rand(4096, 3, generator=g) * 0.5
    target = (torch.sin(x[:, :1] * 2 * np.pi / 0.04) > 0).float().expand(-1, 3)
    params = [field.grids["color"].feat, *field.color_decoder_parameters()]
    opt = torch.optim.Adam(params, lr=0.01)
    for _ in range(150):
        loss = (field.query(x, "color")["color"] - target).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return float(loss.detach())


def test_a_field_with_hashed_colour_learns_colour_detail():
    cfg = FieldConfig(color_encoding="hash", hash_levels=4, hash_features=2,
                      hash_log2_table=12, hash_coarsest=0.16, hash_finest=0.02)
    field = NeuralField(cfg, torch.tensor([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]]))
    assert field.color_decoder.mlp.layers[0].in_features == 32 + 3 * 32 + 4 * 2
    assert not field.ensure_bounds(torch.zeros(1, 3))  # nothing outside: no growth
    hashed = _fit_stripes(cfg)
    dense = _fit_stripes(FieldConfig(color_encoding="grid"))
    assert hashed < 0.15 and dense > 0.3  # a constant colour scores 0.5
