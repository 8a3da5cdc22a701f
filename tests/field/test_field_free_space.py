"""Free-space initialisation: unobserved space decodes as empty, before and after growth."""

import torch

from neslam.field import FieldConfig, NeuralField


def test_free_space_init_decodes_empty_everywhere_and_after_growth():
    torch.manual_seed(0)
    f = NeuralField.from_points(torch.tensor([[-1.0, -1, -1], [1, 1, 1]]), FieldConfig(),
                                margin=0.2, pretrained=True)
    x = torch.rand(500, 3) * 2 - 1
    with torch.no_grad():
        before = f.query(x)["sdf"]
    f.init_free_space(steps=150)
    trunc = f.cfg.truncation
    with torch.no_grad():
        after = f.query(x)["sdf"]
    assert before.mean() < 0.2 * trunc  # zero features: a faint fog, not free space
    # grid noise (std 0.01) still varies it a little from vertex to vertex
    assert abs(float(after.mean()) - 0.9 * trunc) < 0.02 * trunc
    assert (after - 0.9 * trunc).abs().max() < 0.15 * trunc
    f.ensure_bounds(torch.tensor([[3.0, 0, 0]]), 0.5)  # grows by new vertices
    y = torch.tensor([[2.9, 0.1, 0.2], [3.2, -0.3, 0.1]])
    with torch.no_grad():
        grown = f.query(y)["sdf"]
    assert (grown - 0.9 * trunc).abs().max() < 0.15 * trunc
    # mapping can still carve a surface: the SDF head is not saturated there
    g = torch.autograd.functional.jacobian(lambda v: f.query(v[None])["sdf"][0], x[0])
    assert torch.isfinite(g).all()
    feat = f.grids["mid"].feat
    feat.requires_grad_(True)
    f.query(x[:50])["sdf"].sum().backward()
    assert feat.grad.abs().sum() > 1e-3
