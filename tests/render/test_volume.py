from types import SimpleNamespace

import numpy as np
import torch
from torch import nn

from neslam.field import FieldConfig, NeuralField
from neslam.render import render_rays, sample_along_rays
from neslam.render.volume import expected_depth, sdf_weights


class PlaneField(nn.Module):
    """Analytic stub: solid behind the plane z = z0 (world), colour = a fixed rgb."""

    def __init__(self, z0=2.0, beta=0.01, sdf=True, dtype=torch.float32):
        super().__init__()
        self.z0 = z0
        self.cfg = SimpleNamespace(sdf=sdf, beta_min=1e-4)
        self.beta = nn.Parameter(torch.tensor(beta - 1e-4, dtype=dtype))
        self.register_buffer("_bounds", torch.tensor([[-5.0, -5, -5], [5, 5, 5]], dtype=dtype))

    @property
    def bounds(self):
        return self._bounds

    def query(self, x, stage="fine", coarse=True):
        s = self.z0 - x[:, 2]
        if not self.cfg.sdf:
            s = s * 200.0  # negated occupancy logit, sharp step at the plane
        out = {"sdf": s, "sdf_mid": s, "sdf_coarse": s}
        if stage == "color":
            out["color"] = torch.tensor([0.2, 0.5, 0.8], dtype=x.dtype).expand(x.shape[0], 3)
        return out


class TableField(nn.Module):
    """Stub returning given SDF values, to differentiate rendering w.r.t. them."""

    def __init__(self, table):
        super().__init__()
        self.table = table
        self.cfg = SimpleNamespace(sdf=True, beta_min=0.0)
        self.beta = torch.tensor(0.05, dtype=table.dtype)

    def query(self, x, stage="fine", coarse=True):
        return {"sdf": self.table.reshape(-1), "sdf_coarse": 0.5 * self.table.reshape(-1)}


def _rays(n, tilt=0.0):
    o = torch.zeros(n, 3)
    d = torch.stack([torch.linspace(-tilt, tilt, n), torch.linspace(tilt, -tilt, n),
                     torch.ones(n)], -1)
    return o, d


def reference_depth(z0: float, beta: float) -> float:
    """Expected termination depth of a frontal ray, by dense numerical integration."""
    t = np.linspace(0.0, z0 + 60 * beta, 400_001)
    x = t - z0  # -sdf
    sigma = np.where(x <= 0, 0.5 * np.exp(x / beta), 1 - 0.5 * np.exp(-x / beta)) / beta
    dt = t[1] - t[0]
    tau = np.concatenate([[0.0], np.cumsum(sigma[:-1] * dt)])
    p = sigma * np.exp(-tau)
    return float((p * t).sum() / (p.sum()))


def test_plane_depth_and_small_variance():
    beta = 0.01
    field = PlaneField(2.0, beta)
    for tilt in (0.0, 0.4):
        o, d = _rays(64, tilt)
        n = o.shape[0]
        t = sample_along_rays(torch.full((n,), 0.1), torch.full((n,), 5.0), 32, 16,
                              torch.full((n,), 2.0), torch.full((n,), 0.03),
                              generator=torch.Generator().manual_seed(0))
        out = render_rays(field, o, d, t, "color")
        w = out["weights"]
        assert torch.all(w >= 0) and torch.all(w.sum(-1) <= 1 + 1e-5)
        assert torch.all((out["depth"] - 2.0).abs() < 0.02)
        assert torch.all(out["var"].sqrt() < 0.03)
        assert torch.allclose(out["color"], torch.tensor([0.2, 0.5, 0.8]) * out["acc"][:, None])
    # Frontal rays agree with the continuous VolSDF integral (the residual is quadrature).
    ref = reference_depth(2.0, beta)
    o, d = _rays(8)
    t = torch.linspace(1.5, 2.5, 2000).expand(8, -1)
    dense = render_rays(field, o, d, t, "fine")
    assert abs(float(dense["depth"].detach().mean()) - ref) < 1e-3


def test_occupancy_variant_plane():
    field = PlaneField(1.5, sdf=False)
    o, d = _rays(16)
    t = torch.linspace(0.1, 4.0, 48).expand(16, -1).contiguous()
    out = render_rays(field, o, d, t, "fine")
    step = t[0, 1] - t[0, 0]
    assert torch.all((out["depth"] - 1.5).abs() <= step)
    assert torch.all(out["acc"] > 0.99)
    assert "color" not in out


def test_render_gradcheck_wrt_sdf():
    torch.manual_seed(0)
    t = torch.sort(torch.rand(3, 6, dtype=torch.float64) * 2 + 0.5, dim=-1).values
    o = torch.zeros(3, 3, dtype=torch.float64)
    d = torch.tensor([[0.1, 0.0, 1.0], [0.0, -0.2, 1.0], [0.0, 0.0, 1.0]], dtype=torch.float64)

    def fn(table):
        out = render_rays(TableField(table), o, d, t, "fine")
        return out["depth"], out["var"], out["depth_coarse"], out["var_coarse"]

    table = (torch.rand(3, 6, dtype=torch.float64) - 0.5) * 0.2
    assert torch.autograd.gradcheck(fn, (table.requires_grad_(),))
    sdf = table.detach().requires_grad_()
    beta = torch.tensor(0.03, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(
        lambda s, b: expected_depth(sdf_weights(s, t, d.norm(dim=-1), b), t), (sdf, beta))


def test_neural_field_render_and_stage_gradients():
    field = NeuralField(FieldConfig(), torch.tensor([[-1.0, -1, -1], [1, 1, 3]]))
    o, d = _rays(32, 0.3)
    t = sample_along_rays(torch.full((32,), 0.1), torch.full((32,), 3.0), 32, 16,
                          torch.full((32,), 1.5), torch.full((32,), 0.05),
                          generator=torch.Generator().manual_seed(0))
    out = render_rays(field, o, d, t, "color")
    for k in ("depth", "var", "depth_coarse", "var_coarse", "acc"):
        assert out[k].shape == (32,) and torch.isfinite(out[k]).all()
    assert out["weights"].shape == out["sdf"].shape == (32, 48)
    assert out["color"].shape == (32, 3)
    field.set_trainable("mid")
    out = render_rays(field, o, d, t, "fine")
    (out["depth"].sum() + out["var"].sum()).backward()
    assert field.grids["mid"].feat.grad is not None
    assert field.grids["mid"].feat.grad.abs().sum() > 0
    assert field.grids["fine"].feat.grad is None


def test_deferred_color_decodes_only_samples_with_weight():
    """``field.color_min_weight``: a render that trains no map value (tracking's, novel
    views) decodes colour only where the weight exceeds it, which is the full render with the
    other samples' colour set to zero, within the bound it states; a render that trains the
    map, or a threshold of 0, decodes every sample."""
    from dataclasses import replace

    torch.manual_seed(0)
    field = NeuralField(FieldConfig(grid_init_std=0.5, beta_init=0.02, color_min_weight=0.0),
                        torch.tensor([[-1.0, -1, -1], [1, 1, 3]]))
    o, d = _rays(64, 0.3)
    t = sample_along_rays(torch.full((64,), 0.1), torch.full((64,), 3.0), 32, 16,
                          torch.full((64,), 1.5), torch.full((64,), 0.05),
                          generator=torch.Generator().manual_seed(0))
    full = render_rays(field, o, d, t, "color")
    pts = (o[:, None] + t[..., None] * d[:, None]).reshape(-1, 3)
    rgb = field.query(pts, "color")["color"].view(64, 48, 3)
    field.cfg = replace(field.cfg, color_min_weight=0.01)
    trained = render_rays(field, o, d, t, "color")  # the map's values require grad here
    torch.testing.assert_close(trained["color"], full["color"], rtol=0, atol=0)
    o = o.clone().requires_grad_(True)
    with field.frozen():
        part = render_rays(field, o, d, t, "color")
    w = full["weights"]
    kept = w > 0.01
    assert 0.01 < kept.float().mean() < 0.9  # the threshold drops some samples, not all
    ref = (w[..., None] * rgb * kept[..., None]).sum(1)
    torch.testing.assert_close(part["color"], ref, rtol=1e-5, atol=1e-6)
    bound = (w * ~kept).sum(-1)
    gap = (full["color"] - part["color"]).abs().amax(-1)
    assert (gap <= bound + 1e-6).all() and gap.amax() > 0
    for k in ("depth", "var", "depth_coarse"):
        torch.testing.assert_close(part[k], full[k], rtol=0, atol=0)
    # the pose's gradient (here the ray origins') flows through the decoded rows
    (g,) = torch.autograd.grad(part["color"].sum(), o)
    assert torch.isfinite(g).all() and g.abs().sum() > 0
    with torch.no_grad():
        torch.testing.assert_close(render_rays(field, o, d, t, "color")["color"],
                                   part["color"].detach())
