from types import SimpleNamespace

import pytest
import torch
from torch import nn

from neslam.errors import ShapeError
from neslam.geometry import Intrinsics, make_pose
from neslam.render import render_image


class TiltedPlaneField(nn.Module):
    """Stub: solid behind the world plane n . x = c; colour encodes x (to check chunking)."""

    def __init__(self, n=(0.0, 0.2, 1.0), c=2.0, beta=0.005):
        super().__init__()
        n = torch.tensor(n)
        self.n, self.c = n / n.norm(), c
        self.cfg = SimpleNamespace(sdf=True, beta_min=1e-4)
        self.beta = nn.Parameter(torch.tensor(beta - 1e-4))
        self.register_buffer("_bounds", torch.tensor([[-9.0, -9, -9], [9, 9, 9]]))

    @property
    def bounds(self):
        return self._bounds

    def query(self, x, stage="fine", coarse=True):
        s = self.c - x @ self.n
        out = {"sdf": s, "sdf_mid": s, "sdf_coarse": s}
        if stage == "color":
            out["color"] = torch.sigmoid(x)
        return out


INTR = Intrinsics(40.0, 40.0, 15.5, 11.5, 32, 24)


def analytic_depth(field, intr):
    v, u = torch.meshgrid(torch.arange(intr.height), torch.arange(intr.width), indexing="ij")
    d = torch.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy,
                     torch.ones_like(u, dtype=torch.float32)], -1)
    return field.c / (d @ field.n)  # ray-plane intersection, camera at the origin


def test_render_image_depth_without_prior_uses_rendered_prior():
    field = TiltedPlaneField()
    out = render_image(field, torch.eye(4), INTR, 0.1, 6.0, chunk=100)
    assert out["color"].shape == (24, 32, 3) and out["depth"].shape == (24, 32)
    assert out["std"].shape == (24, 32)
    ref = analytic_depth(field, INTR)
    assert (out["depth"] - ref).abs().max() < 0.02
    assert out["std"].max() < 0.05


def test_render_image_chunk_invariant_and_prior():
    field = TiltedPlaneField()
    a = render_image(field, make_pose(torch.eye(3), torch.tensor([0.1, 0.0, 0.2])), INTR,
                     0.1, 6.0, chunk=77)
    b = render_image(field, make_pose(torch.eye(3), torch.tensor([0.1, 0.0, 0.2])), INTR,
                     0.1, 6.0, chunk=4096)
    for k in a:
        torch.testing.assert_close(a[k], b[k], atol=1e-5, rtol=0)
    prior = analytic_depth(field, INTR)
    c = render_image(field, torch.eye(4), INTR, 0.1, 6.0, prior_depth=prior,
                     prior_std=torch.full_like(prior, 0.02))
    assert (c["depth"] - prior).abs().max() < 0.02


def test_render_image_with_holes_renders_each_ray_as_alone():
    """A prior with holes: hole pixels render as with no prior at all, the others as with a
    complete prior (the rendered-prior passes run on the hole rays only)."""
    field = TiltedPlaneField()
    prior = analytic_depth(field, INTR) + 0.01
    holes = torch.zeros_like(prior, dtype=torch.bool)
    holes[3:9, 4:12] = True
    holes[20, 30] = True
    std = torch.full_like(prior, 0.02)
    a = render_image(field, torch.eye(4), INTR, 0.1, 6.0, chunk=100,
                     prior_depth=torch.where(holes, 0.0, prior), prior_std=std)
    none = render_image(field, torch.eye(4), INTR, 0.1, 6.0, chunk=100)
    full = render_image(field, torch.eye(4), INTR, 0.1, 6.0, chunk=100, prior_depth=prior,
                        prior_std=std)
    for k in a:
        torch.testing.assert_close(a[k][holes], none[k][holes], atol=1e-5, rtol=0)
        torch.testing.assert_close(a[k][~holes], full[k][~holes], atol=1e-5, rtol=0)


def test_render_image_bad_input():
    field = TiltedPlaneField()
    with pytest.raises(ShapeError):
        render_image(field, torch.eye(3), INTR, 0.1, 6.0)
    with pytest.raises(ShapeError):
        render_image(field, torch.full((4, 4), float("nan")), INTR, 0.1, 6.0)
    with pytest.raises(ShapeError):
        render_image(field, torch.eye(4), INTR, 0.1, 6.0, prior_depth=torch.ones(3, 3))
