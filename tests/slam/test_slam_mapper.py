"""neslam.slam.mapper: ray batches, the stage schedule, the mapping loss, divergence handling
(a map fitted to one frame of the tiny room, the `fitted` fixture of conftest.py)."""

import copy

import pytest
import torch

from neslam.geometry import pose_inverse
from neslam.slam.mapper import Mapper, sample_window_rays, stage_of


def test_stage_schedule():
    stages = [stage_of(i, 10, 0.4, 0.6) for i in range(10)]
    assert stages == ["mid"] * 4 + ["fine"] * 2 + ["color"] * 4


def test_window_rays_follow_pixels(fitted):
    kf = fitted["kf"]
    rays = sample_window_rays([kf], 64, torch.Generator().manual_seed(0))
    # every ray's target point (origin + depth * dir) back-projects into the frame at its depth
    pts = rays.origins + rays.depth[:, None] * rays.dirs
    cam = (pose_inverse(kf.pose) @ torch.cat([pts, torch.ones(64, 1)], 1).T).T
    torch.testing.assert_close(cam[:, 2], rays.depth, atol=1e-4, rtol=1e-4)
    assert (rays.depth > 0).all() and (rays.std > 0).all()


def test_mapping_reduces_depth_error(fitted):
    assert fitted["after"] < 0.5 * fitted["before"], (fitted["before"], fitted["after"])


def test_sdf_rays_beyond_rendered_pixels(fitted, fast_cfg):
    """``sdf_rays > n_pixels``: more rays are drawn, only ``n_pixels`` of them are rendered,
    and the SDF term sees all of them (its loss changes with the rays past the prefix)."""
    kf = fitted["kf"]
    cfg = fast_cfg("mapping.n_pixels=64", "mapping.sdf_rays=256", "mapping.sdf_weight=1")
    field = copy.deepcopy(fitted["field"])
    mapper = Mapper.from_config(field, cfg, 0)
    assert mapper.rays_per_iter() == 256
    rays = sample_window_rays([kf], mapper.rays_per_iter(), torch.Generator().manual_seed(1))
    assert len(rays) == 256 and len(rays.head(64)) == 64
    torch.testing.assert_close(rays.head(64).depth, rays.depth[:64])
    _, parts = mapper.loss(rays, "color")
    assert {"depth_fine", "sdf", "color", "eikonal"} <= set(parts)
    # the same first 64 rays with a different tail: the SDF term differs, the render does not
    tail = sample_window_rays([kf], 256, torch.Generator().manual_seed(2))
    mixed = type(rays)(*(torch.cat([a[:64], b[64:]]) for a, b in zip(
        (rays.origins, rays.dirs, rays.depth, rays.std, rays.color),
        (tail.origins, tail.dirs, tail.depth, tail.std, tail.color))))
    mapper_b = Mapper.from_config(field, cfg, 0)
    _, parts_b = mapper_b.loss(mixed, "color")
    mapper_c = Mapper.from_config(field, cfg, 0)
    _, parts_c = mapper_c.loss(rays, "color")
    assert parts_c == parts  # same seed, same rays: deterministic
    assert parts_b["sdf"] != parts["sdf"]
    assert parts_b["depth_fine"] == pytest.approx(parts["depth_fine"], rel=1e-5)
    cfg_off = fast_cfg("mapping.n_pixels=64", "mapping.sdf_rays=256", "mapping.sdf_weight=0")
    assert Mapper.from_config(field, cfg_off, 0).rays_per_iter() == 64


def reference_mapping_loss(mapper, rays, stage):
    """Mapper.loss rebuilt from the public parts, decoding render and SDF samples apart (as
    the mapper did before it shared one decoding between them); same random draws."""
    from neslam.render import render_rays, sample_along_rays
    from neslam.render.losses import color_l1, depth_nll_loss, eikonal_loss
    from neslam.slam.mapper import sdf_supervision

    r, m, f = mapper.render, mapper.mapping, mapper.field
    near = torch.full((len(rays),), r.near)
    t_all = sample_along_rays(near, torch.full_like(near, r.far), r.n_strat, r.n_surface,
                              prior_depth=rays.depth,
                              prior_std=rays.std.clamp(min=r.surface_std_min),
                              generator=mapper.gen_dev, perturb=True)
    n, k = min(m.n_pixels, len(rays)), min(m.sdf_rays, len(rays))
    head = rays.head(n)
    out = render_rays(f, head.origins, head.dirs, t_all[:n], stage)
    v_min = m.min_render_std ** 2
    loss = depth_nll_loss(out["depth"], out["var"].clamp_min(v_min), head.depth, head.std)
    u = torch.rand(k, m.sdf_samples, generator=mapper.gen_cpu)
    d_k = rays.depth[:k]
    t_s = torch.cat([r.near + u * (d_k[:, None] + m.sdf_band - r.near), t_all[:k]], 1)
    loss = loss + m.sdf_weight * sdf_supervision(f, rays.origins[:k], rays.dirs[:k], t_s, d_k,
                                                 m.sdf_band)
    if stage == "color":
        loss = loss + depth_nll_loss(out["depth_coarse"], out["var_coarse"].clamp_min(v_min),
                                     head.depth, head.std)
        loss = loss + m.color_weight * color_l1(out["color"], head.color)
        e = min(m.eikonal_points, n)
        w = torch.rand(e, generator=mapper.gen_cpu) * 2 - 1
        x = head.origins[:e] + head.dirs[:e] * (head.depth[:e] + f.cfg.truncation * w)[:, None]
        loss = loss + m.eikonal_weight * eikonal_loss(f, x)
    return loss


def test_occupancy_field_maps_with_the_rendering_losses_alone(fitted, fast_cfg):
    """The "w/o SDF" ablation: no metric SDF L1 and no Eikonal term on occupancy logits."""
    from neslam.field import FieldConfig, NeuralField

    kf = fitted["kf"]
    cfg = fast_cfg("mapping.n_pixels=64", "mapping.sdf_rays=128", "mapping.sdf_weight=10",
                   "field.sdf=false")
    occ = NeuralField(FieldConfig(**{**vars(fitted["field"].cfg), "sdf": False}),
                      fitted["field"]._bounds.clone())
    rays = sample_window_rays([kf], 128, torch.Generator().manual_seed(1))
    loss, parts = Mapper.from_config(occ, cfg, 0).loss(rays, "color")
    assert torch.isfinite(loss) and {"depth_fine", "color"} <= set(parts)
    assert not {"sdf", "eikonal"} & set(parts)
    _, parts_sdf = Mapper.from_config(fitted["field"], cfg, 0).loss(rays, "color")
    assert {"sdf", "eikonal"} <= set(parts_sdf)


@pytest.mark.parametrize("sdf_rays", [32, 64, 128])  # fewer, as many and more than rendered
@pytest.mark.parametrize("stage", ["mid", "fine", "color"])
def test_shared_decoding_matches_separate_render_and_sdf_terms(fitted, fast_cfg, stage,
                                                               sdf_rays):
    kf = fitted["kf"]
    cfg = fast_cfg("mapping.n_pixels=64", f"mapping.sdf_rays={sdf_rays}")
    field = copy.deepcopy(fitted["field"])
    rays = sample_window_rays([kf], max(64, sdf_rays), torch.Generator().manual_seed(3))
    params = [g.feat for g in field.grids.values()]
    got, _ = Mapper.from_config(field, cfg, 5).loss(rays, stage)
    ref = reference_mapping_loss(Mapper.from_config(field, cfg, 5), rays, stage)
    torch.testing.assert_close(got, ref, rtol=1e-5, atol=1e-6)
    g_got = torch.autograd.grad(got, params, allow_unused=True)
    g_ref = torch.autograd.grad(ref, params, allow_unused=True)
    for a, b in zip(g_got, g_ref):
        assert (a is None) == (b is None)
        if a is not None:
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-7)


@pytest.mark.parametrize("lr_beta", [0.0, 0.005])
def test_lr_beta_alone_decides_whether_beta_moves(fitted, lr_beta):
    cfg = copy.deepcopy(fitted["cfg"])
    cfg.mapping.lr_beta = lr_beta
    field = copy.deepcopy(fitted["field"])
    before = float(field.beta.detach())
    dec_before = [p.detach().clone() for p in field.color_decoder_parameters()]
    Mapper.from_config(field, cfg, 0).optimize([fitted["kf"]], 6)  # 3 colour-stage steps
    moved = abs(float(field.beta.detach()) - before)
    assert (moved > 1e-5) if lr_beta > 0 else (moved == 0.0)
    # the colour decoder keeps its own rate either way
    assert any(not torch.equal(a, p) for a, p in zip(dec_before,
                                                     field.color_decoder_parameters()))


def test_a_mapping_call_that_leaves_the_map_non_finite_is_rolled_back(fitted, monkeypatch):
    field = copy.deepcopy(fitted["field"])
    mapper = Mapper.from_config(field, fitted["cfg"], 0)
    before = {k: v.detach().clone() for k, v in field.state_dict().items()}
    real_step = torch.optim.Adam.step

    def poisoned(self, *a, **k):  # a step that writes NaN into the map
        out = real_step(self, *a, **k)
        with torch.no_grad():
            self.param_groups[1]["params"][0].view(-1)[:5] = float("nan")
        return out

    monkeypatch.setattr(torch.optim.Adam, "step", poisoned)
    parts = mapper.optimize([fitted["kf"]], 3)
    assert parts["rolled_back"] and mapper.stats.rolled_back == 1
    for k, v in field.state_dict().items():
        torch.testing.assert_close(v, before[k], rtol=0, atol=0)
    monkeypatch.setattr(torch.optim.Adam, "step", real_step)
    parts = mapper.optimize([fitted["kf"]], 3)  # the run goes on with a healthy map
    assert not parts["rolled_back"] and mapper.stats.rolled_back == 1
    assert any(not torch.equal(v, before[k]) for k, v in field.state_dict().items())


def test_non_finite_batches_are_skipped_and_counted(fitted, monkeypatch):
    field = copy.deepcopy(fitted["field"])
    mapper = Mapper.from_config(field, fitted["cfg"], 0)
    before = {k: v.detach().clone() for k, v in field.state_dict().items()}
    monkeypatch.setattr(Mapper, "_loss", lambda self, rays, stage, *rest: (
        torch.tensor(float("nan"), requires_grad=True), {}, None))
    parts = mapper.optimize([fitted["kf"]], 4)
    assert parts["skipped_nonfinite"] == 4 and not parts["rolled_back"]
    for k, v in field.state_dict().items():
        torch.testing.assert_close(v, before[k], rtol=0, atol=0)


def test_detail_hash_moves_only_in_the_stages_that_train_it(fitted):
    field = copy.deepcopy(fitted["field"])
    detail = field.grids["detail"].feat
    with torch.no_grad():
        detail.zero_()
    cfg = copy.deepcopy(fitted["cfg"])
    cfg.mapping.mid_ratio, cfg.mapping.fine_ratio = 1.0, 1.0  # a call of mid stage alone
    Mapper.from_config(field, cfg, 0).optimize([fitted["kf"]], 3)
    assert float(detail.detach().abs().max()) == 0.0
    cfg.mapping.mid_ratio, cfg.mapping.fine_ratio = 0.0, 0.5  # fine, then colour
    Mapper.from_config(field, cfg, 0).optimize([fitted["kf"]], 4)
    assert float(detail.detach().abs().max()) > 0.0
    cfg.mapping.lr_detail = 0.0
    before = detail.detach().clone()
    Mapper.from_config(field, cfg, 0).optimize([fitted["kf"]], 4)
    assert torch.equal(detail.detach(), before)


def test_surface_colour_term_moves_only_the_colour(fitted, fast_cfg):
    # the colour-stage loss with observed-surface colour points: a term of its own, whose
    # gradient adds to the colour grid alone; the geometry grids get the same as without
    kf = fitted["kf"]
    cfg = fast_cfg("mapping.n_pixels=64", "mapping.sdf_rays=64",
                   "mapping.surface_color_points=256", "mapping.surface_color_weight=0.5")
    field = copy.deepcopy(fitted["field"])
    rays = sample_window_rays([kf], 64, torch.Generator().manual_seed(3))
    surface = sample_window_rays([kf], 256, torch.Generator().manual_seed(4))
    names = ["coarse", "mid", "fine", "detail", "color"]
    params = [field.grids[n].feat for n in names]

    def grads(surf):
        mapper = Mapper.from_config(field, cfg, 5)
        loss, parts, _ = mapper._loss(rays, "color", False, None, surf)
        return parts, dict(zip(names, torch.autograd.grad(loss, params, allow_unused=True)))

    with_parts, with_g = grads(surface)
    without_parts, without_g = grads(None)
    assert "surface_color" in with_parts and "surface_color" not in without_parts
    assert 0 < with_parts["surface_color"] < 1
    for n in ("coarse", "mid", "fine", "detail"):
        torch.testing.assert_close(with_g[n], without_g[n], rtol=0, atol=0)
    assert not torch.equal(with_g["color"], without_g["color"])
