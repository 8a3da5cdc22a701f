"""The geometry detail hash (FieldConfig.detail_levels): a residual added to the fine SDF."""

import pytest
import torch

from neslam.errors import ConfigError
from neslam.field import FieldConfig, NeuralField
from neslam.render.losses import sdf_gradient

BOUNDS = torch.tensor([[-1.0, -0.5, 0.0], [1.5, 1.0, 2.5]])


def _pair():
    off = NeuralField(FieldConfig(detail_levels=0), BOUNDS)
    on = NeuralField(FieldConfig(detail_levels=3), BOUNDS)
    missing, unexpected = on.load_state_dict(off.state_dict(), strict=False)
    assert sorted(missing) == ["grids.detail.feat", "grids.detail.inv_voxel"] and not unexpected
    return off, on


def test_detail_starts_at_zero_and_adds_to_the_fine_sdf_only():
    off, on = _pair()
    x = torch.rand(200, 3) * 2 - 0.5
    torch.testing.assert_close(on.query(x, "fine")["sdf"], off.query(x, "fine")["sdf"])
    with torch.no_grad():
        on.grids["detail"].feat.uniform_(-0.01, 0.01)
    q_on, q_off = on.query(x, "fine"), off.query(x, "fine")
    inside = on.inside(x)
    assert 0 < int(inside.sum()) < len(x)
    # outside the bounds is empty space, detail or not
    expected = torch.where(inside, q_off["sdf"] + on.grids["detail"](x).sum(dim=-1),
                           q_off["sdf"])
    torch.testing.assert_close(q_on["sdf"], expected)
    assert not torch.allclose(q_on["sdf"], q_off["sdf"])
    # the mid stage and the coarse / mid levels never see it
    torch.testing.assert_close(on.query(x, "mid")["sdf"], off.query(x, "mid")["sdf"])
    torch.testing.assert_close(q_on["sdf_mid"], q_off["sdf_mid"])
    torch.testing.assert_close(q_on["sdf_coarse"], q_off["sdf_coarse"])


def test_detail_trains_in_the_fine_and_colour_stages():
    field = NeuralField(FieldConfig(detail_levels=2), BOUNDS)
    detail = field.grids["detail"].feat
    assert not any(p is detail for p in field.grid_parameters("mid"))
    assert any(p is detail for p in field.grid_parameters("fine"))
    assert any(p is detail for p in field.grid_parameters("color"))
    field.set_trainable("fine")
    x = torch.rand(64, 3)
    field.query(x, "fine")["sdf"].sum().backward()
    # each point's 8 corner weights per level sum to one
    assert detail.grad.sum().item() == pytest.approx(64 * 2, rel=1e-4)


def test_detail_spatial_gradient_matches_finite_differences():
    field = NeuralField(FieldConfig(detail_levels=3, kernel="torch"), BOUNDS)
    with torch.no_grad():
        field.grids["detail"].feat.uniform_(-0.02, 0.02)
    field = field.double()
    x = (torch.rand(16, 3, dtype=torch.float64) * 1.5).requires_grad_(True)
    g = sdf_gradient(field, x, create_graph=False)
    eps = 1e-6
    for a in range(3):
        e = torch.zeros(3, dtype=torch.float64)
        e[a] = eps
        with torch.no_grad():
            fd = (field.sdf(x + e) - field.sdf(x - e)) / (2 * eps)
        torch.testing.assert_close(g[:, a], fd, rtol=1e-4, atol=1e-6)


def test_detail_config_is_checked():
    with pytest.raises(ConfigError, match="detail_levels"):
        FieldConfig(detail_levels=-1)
    with pytest.raises(ConfigError, match="detail_finest"):
        FieldConfig(detail_levels=2, detail_finest=0.2, detail_coarsest=0.1)
    with pytest.raises(ConfigError, match="detail_log2_table"):
        FieldConfig(detail_levels=2, detail_log2_table=30)

