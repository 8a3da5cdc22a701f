import dataclasses

import pytest
import torch

from neslam.errors import ConfigError, DataError, ShapeError
from neslam.field import FieldConfig, NeuralField
from neslam.field.encoding import fourier_encode, gaussian_fourier_matrix

BOUNDS = torch.tensor([[-1.0, -0.5, 0.0], [1.5, 1.0, 2.5]])


def test_query_keys_and_shapes():
    field = NeuralField(FieldConfig(), BOUNDS)
    x = torch.rand(100, 3) * 2 - 0.5
    mid = field.query(x, "mid")
    assert set(mid) == {"sdf_coarse", "sdf_mid", "sdf"}
    assert torch.equal(mid["sdf"], mid["sdf_mid"])
    fine = field.query(x, "fine")
    assert not torch.equal(fine["sdf"], fine["sdf_mid"])  # the fine residual is added
    col = field.query(x, "color")
    assert col["color"].shape == (100, 3) and col["sdf"].shape == (100,)
    assert torch.all((col["color"] >= 0) & (col["color"] <= 1))
    torch.testing.assert_close(field.sdf(x), fine["sdf"])
    torch.testing.assert_close(field.sdf(x, chunk=7), fine["sdf"])
    assert field.color(x).shape == (100, 3)
    assert all(v.dtype == torch.float32 for v in col.values())
    t = field.cfg.truncation
    assert torch.all(fine["sdf_mid"].abs() <= t + 1e-6)


def test_bounds_snapped_and_outside_is_empty_space():
    field = NeuralField(FieldConfig(), BOUNDS)
    b = field.bounds
    assert torch.all(b[0] <= BOUNDS[0]) and torch.all(b[1] >= BOUNDS[1])
    step = field.cfg.bounds_step
    assert torch.allclose(b / step, (b / step).round())  # multiples of the bounds step
    assert (b[1] - b[0] < BOUNDS[1] - BOUNDS[0] + 2 * step).all()
    # the coarse grid spans whole coarse voxels, the finer ones just the bounds
    for lvl in ("coarse", "mid", "fine"):  # colour is an unbounded hash encoding
        grid = field.grids[lvl]
        lo, hi = grid.origin, grid.extent_max
        assert torch.all(lo <= b[0] + 1e-5) and torch.all(hi >= b[1] - 1e-5)
        if lvl != "coarse":
            assert torch.all(hi - lo < b[1] - b[0] + 2 * grid.voxel)
    far = torch.tensor([[50.0, 0.0, 0.0], [0.0, -30.0, 1.0]])
    q = field.query(far, "color")
    assert torch.all(q["sdf"] == field.cfg.truncation)
    assert torch.all(q["sdf_coarse"] == field.cfg.truncation)
    assert torch.all(q["color"] == 0)


def test_from_points_and_ensure_bounds_keep_the_map():
    pts = torch.rand(1000, 3) * torch.tensor([3.0, 2.0, 4.0]) + torch.tensor([-1.0, 0, 0.5])
    pts[0] = float("nan")  # invalid depth back-projections are ignored
    field = NeuralField.from_points(pts, FieldConfig(margin=0.3), pretrained=False)
    assert torch.all(field.bounds[0] <= torch.tensor([-1.3, -0.3, 0.2]))
    x = torch.rand(300, 3) * 2
    before = field.query(x, "color")
    assert not field.ensure_bounds(pts[1:])
    params = [p for p in field.parameters()]
    assert field.ensure_bounds(torch.tensor([[6.5, -4.0, 0.0]]))
    assert field.bounds[1, 0] >= 6.5 and field.bounds[0, 1] <= -4.0
    assert field.inside(torch.tensor([[6.5, -4.0, 0.0]])).all()
    after = field.query(x, "color")
    for k in before:
        torch.testing.assert_close(after[k], before[k], atol=1e-4, rtol=0)
    assert any(p is not q for p, q in zip(field.parameters(), params))


def test_bad_input():
    with pytest.raises(ShapeError):
        NeuralField(FieldConfig(), torch.tensor([[0.0, 0, 0], [float("nan"), 1, 1]]))
    with pytest.raises(ShapeError):
        NeuralField(FieldConfig(), torch.tensor([[0.0, 0, 0], [-1.0, 1, 1]]))
    with pytest.raises(ShapeError):
        NeuralField(FieldConfig(), torch.tensor([[0.0, 0, 0], [1e4, 1, 1]]))
    with pytest.raises(ShapeError):
        NeuralField.from_points(torch.zeros(0, 3), pretrained=False)
    with pytest.raises(ConfigError, match="voxel_mid"):
        FieldConfig(voxel_mid=-0.1)
    with pytest.raises(ConfigError, match="bogus"):
        FieldConfig.from_dict({"bogus": 1})
    field = NeuralField(FieldConfig(), BOUNDS)
    with pytest.raises(ConfigError, match="stage"):
        field.query(torch.zeros(3, 3), "rgb")
    with pytest.raises(ShapeError):
        field.query(torch.zeros(3, 2))
    with pytest.raises(DataError):
        field.load_pretrained_decoders("/nonexistent/decoders.pt")


def test_occupancy_variant():
    field = NeuralField(FieldConfig(sdf=False), BOUNDS)
    x = torch.cat([torch.rand(10, 3), torch.tensor([[40.0, 0, 0]])])
    q = field.query(x, "fine")
    assert {"occupancy", "occupancy_mid", "occupancy_coarse"} <= set(q)
    torch.testing.assert_close(q["occupancy"], torch.sigmoid(-q["sdf"]))
    assert q["occupancy"][-1] < 1e-6


def test_grid_parameter_stages_and_beta():
    field = NeuralField(FieldConfig(), BOUNDS)
    g = field.grids
    assert field.grid_parameters("mid") == [g["mid"].feat]
    assert field.grid_parameters("fine") == [g["mid"].feat, g["fine"].feat, g["detail"].feat]
    assert len(field.grid_parameters("color")) == 5  # coarse, mid, fine, colour, detail
    plain = NeuralField(FieldConfig(detail_levels=0), BOUNDS)
    assert plain.grid_parameters("fine") == [plain.grids["mid"].feat, plain.grids["fine"].feat]
    assert "detail" not in plain.grids
    assert isinstance(field.beta, torch.nn.Parameter)
    assert torch.isclose(field.effective_beta(), torch.tensor(field.cfg.beta_init))
    field.set_trainable(None)
    assert not any(p.requires_grad for p in field.grid_parameters("color"))


def test_fourier_features_deterministic():
    B1 = gaussian_fourier_matrix(8, 2.0, 5)
    torch.manual_seed(123)
    assert torch.equal(B1, gaussian_fourier_matrix(8, 2.0, 5))
    x = torch.rand(4, 3)
    enc = fourier_encode(x, B1)
    assert enc.shape == (4, 16)
    assert torch.allclose(enc[:, :8] ** 2 + enc[:, 8:] ** 2, torch.ones(4, 8))


def test_state_dict_roundtrip_same_outputs():
    a = NeuralField(FieldConfig(seed=1), BOUNDS)
    b = NeuralField(dataclasses.replace(FieldConfig(), seed=2), BOUNDS)
    x = torch.rand(20, 3)
    assert not torch.allclose(a.sdf(x), b.sdf(x))
    b.load_state_dict(a.state_dict())
    torch.testing.assert_close(a.query(x, "color")["color"], b.query(x, "color")["color"])


def test_query_in_blocks_without_gradients_equals_one_block():
    torch.manual_seed(0)
    bounds = torch.tensor([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
    one = NeuralField(FieldConfig(query_chunk=10**6), bounds=bounds)
    blocks = NeuralField(FieldConfig(query_chunk=333), bounds=bounds)
    blocks.load_state_dict(one.state_dict())
    x = torch.rand(1000, 3) * 2.4 - 1.2  # some points outside: empty space in every block
    with torch.no_grad():
        a, b = one.query(x, "color"), blocks.query(x, "color")
    assert set(a) == set(b)
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-5, atol=1e-6)
    # with gradients the query stays one block (nothing to gain), and still agrees
    q = blocks.query(x, "fine")["sdf"]
    assert q.requires_grad
    torch.testing.assert_close(q.detach(), a["sdf"], rtol=1e-5, atol=1e-6)
    with pytest.raises(ConfigError, match="query_chunk"):
        FieldConfig(query_chunk=0)


def test_frozen_blocks_map_gradients_and_restores_flags():
    field = NeuralField(FieldConfig(), BOUNDS)
    x = (torch.rand(64, 3) * 0.5).requires_grad_(True)
    before = {n: p.requires_grad for n, p in field.named_parameters()}
    with field.frozen():
        assert not any(p.requires_grad for p in field.parameters())
        q = field.query(x, "color")
        (g,) = torch.autograd.grad(q["sdf"].sum() + q["color"].sum(), [x])
    assert torch.isfinite(g).all() and g.abs().sum() > 0  # the points still get gradients
    assert {n: p.requires_grad for n, p in field.named_parameters()} == before
    assert any(before.values())


def test_surface_color_is_the_colour_and_trains_no_geometry():
    # the same colour as the field's query; its gradient reaches the colour grid and the
    # colour decoder only: every geometry grid and decoder stays without one
    torch.manual_seed(0)
    pts = torch.rand(500, 3) * 2
    f = NeuralField.from_points(pts, FieldConfig(detail_levels=2, detail_log2_table=10))
    for p in f.parameters():
        p.requires_grad_(True)
    x = torch.rand(300, 3) * 2
    x[:5] = 50.0  # outside the bounds: black
    got = f.surface_color(x)
    torch.testing.assert_close(got, f.query(x, "color")["color"])
    assert got[:5].abs().max() == 0
    got.sum().backward()
    assert f.grids["color"].feat.grad.abs().sum() > 0
    assert any(p.grad is not None and p.grad.abs().sum() > 0
               for p in f.color_decoder.parameters())
    for name in ("coarse", "mid", "fine", "detail"):
        assert f.grids[name].feat.grad is None, name
    assert all(p.grad is None for p in f.decoders.parameters())
    # decoder=False: the same colour, and the colour grid alone gets the gradient
    f.zero_grad(set_to_none=True)
    grid_only = f.surface_color(x, decoder=False)
    torch.testing.assert_close(grid_only, got.detach())
    grid_only.sum().backward()
    assert f.grids["color"].feat.grad.abs().sum() > 0
    assert all(p.grad is None for p in f.color_decoder.parameters())
    with pytest.raises(ShapeError):
        f.surface_color(torch.zeros(4, 2))
