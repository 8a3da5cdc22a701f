"""Mapping and tracking on a tiny synthetic room (80x60)."""

import copy
import math

import pytest
import torch

from neslam.data import open_dataset
from neslam.geometry import pose_inverse, se3_log
from neslam.render import render_image
from neslam.slam import NeSLAM
from neslam.slam.keyframes import frame_points
from neslam.slam.mapper import Mapper, sample_window_rays, stage_of
from neslam.slam.tracker import Tracker, TrackTarget, constant_velocity, perturb_pose


def depth_error_cm(field, kf, frame):
    r = render_image(field, kf.pose, frame.intrinsics, 0.1, 6.0, prior_depth=kf.depth,
                     prior_std=kf.std.clamp(min=0.03), n_strat=8, n_surface=8)
    ref = torch.from_numpy(frame.depth_clean)
    valid = ref > 0
    # median: a few rays through not-yet-fitted grid cells stop early and dominate the mean
    return float((r["depth"][valid] - ref[valid]).abs().median() * 100)


@pytest.fixture(scope="module")
def fitted(tiny_room, fast_cfg):
    """A map fitted (GT pose) to frame 0, its depth error before and after."""
    cfg = fast_cfg("mapping.n_pixels=512")
    torch.set_num_threads(1)
    ds = open_dataset(tiny_room)
    slam = NeSLAM(cfg)
    slam.out = None
    slam._gen_kf = torch.Generator().manual_seed(0)
    frame = ds[0]
    kf = slam._prepare(frame, torch.from_numpy(frame.pose))
    field = slam._make_field(frame_points(kf, 2048, slam._gen_kf), kf.pose)
    before = depth_error_cm(field, kf, frame)
    Mapper(field, cfg, 0).optimize([kf], 60)
    after = depth_error_cm(field, kf, frame)
    return {"cfg": cfg, "ds": ds, "field": field, "kf": kf, "frame": frame, "before": before,
            "after": after}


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


def pose_error(T_a, T_b):
    xi = se3_log((pose_inverse(T_a) @ T_b)[None].double())[0]
    return float(xi[:3].norm()), math.degrees(float(xi[3:].norm()))


def test_tracking_recovers_small_perturbation(fitted):
    cfg, kf = copy.deepcopy(fitted["cfg"]), fitted["kf"]
    cfg.tracking.iters, cfg.tracking.n_pixels = 30, 256
    gt = kf.pose
    start = perturb_pose(gt, [0.02, -0.015, 0.01, 0.01, -0.015, 0.01])
    target = TrackTarget(kf.color, kf.depth, kf.std, kf.intrinsics.matrix_tensor())
    valid = torch.nonzero(kf.depth > 0)
    t0, r0 = pose_error(gt, start)
    ratios = []
    # Several pixel draws: a map fitted to one 80x60 frame pins rotation well but translation
    # only loosely (measured ratios after 30 steps: translation 0.43-0.71, rotation 0.45-0.61
    # over four seeds), so a single draw sits too close to any fixed bound.
    for seed in range(3):
        tracker = Tracker(cfg, lr=1e-3, seed=seed)
        gen = torch.Generator().manual_seed(seed)

        def select(n, gen=gen):
            pick = valid[torch.randint(len(valid), (n,), generator=gen)]
            return pick[:, [1, 0]].float()

        res = tracker.track(fitted["field"], target, start, select)
        assert res.ok, res.reason
        t1, r1 = pose_error(gt, res.pose)
        ratios.append((t1 / t0, r1 / r0))
    t_med = sorted(t for t, _ in ratios)[1]
    r_med = sorted(r for _, r in ratios)[1]
    assert t_med < 0.8 and r_med < 0.65, ratios


def test_tracking_leaves_the_map_untouched_and_matches_a_map_with_gradients(fitted):
    cfg, kf = copy.deepcopy(fitted["cfg"]), fitted["kf"]
    cfg.tracking.iters, cfg.tracking.n_pixels = 4, 128
    field = copy.deepcopy(fitted["field"])
    for p in field.grid_parameters("color") + field.color_decoder_parameters():
        p.requires_grad_(True)  # as the mapper leaves them
    flags = [p.requires_grad for p in field.parameters()]
    target = TrackTarget(kf.color, kf.depth, kf.std, kf.intrinsics.matrix_tensor())
    start = perturb_pose(kf.pose, [0.01, 0.0, -0.01, 0.0, 0.01, 0.0])
    valid = torch.nonzero(kf.depth > 0)

    def run(f):
        gen = torch.Generator().manual_seed(0)
        return Tracker(cfg, lr=1e-3, seed=0).track(
            f, target, start, lambda n: valid[torch.randint(len(valid), (n,), generator=gen)]
            [:, [1, 0]].float())

    res = run(field)
    assert [p.requires_grad for p in field.parameters()] == flags
    assert all(p.grad is None for p in field.parameters())  # no map gradient computed
    # the pose gradient is the same as through a map whose parameters require grad
    ref = run(_Unfrozen(copy.deepcopy(field)))
    assert not torch.equal(ref.pose, start)
    torch.testing.assert_close(res.pose, ref.pose, rtol=0, atol=1e-5)


class _Unfrozen(torch.nn.Module):
    """A field without ``frozen``: the tracker queries it with its parameters as they are."""

    def __init__(self, field):
        super().__init__()
        self.inner = field

    def __getattr__(self, name):
        if name in ("inner", "frozen"):
            return super().__getattr__(name)
        return getattr(self.inner, name)


@pytest.mark.parametrize("color_weight", [0.0, 0.15])
def test_color_weight_zero_tracks_on_depth_alone(fitted, color_weight):
    """The TUM preset turns the colour term off: the frame's colours must then have no
    say in the pose, and with the term on they must."""
    cfg, kf = copy.deepcopy(fitted["cfg"]), fitted["kf"]
    cfg.tracking.iters, cfg.tracking.color_weight = 10, color_weight
    start = perturb_pose(kf.pose, [0.01, -0.01, 0.005, 0.005, -0.01, 0.005])
    valid = torch.nonzero(kf.depth > 0)[:, [1, 0]].float()
    noise = torch.rand(kf.color.shape, generator=torch.Generator().manual_seed(4))
    poses = []
    for color in (kf.color, noise):
        target = TrackTarget(color, kf.depth, kf.std, kf.intrinsics.matrix_tensor())
        gen = torch.Generator().manual_seed(0)
        res = Tracker(cfg, lr=1e-3, seed=0).track(
            fitted["field"], target, start,
            lambda n, gen=gen: valid[torch.randint(len(valid), (n,), generator=gen)])
        assert res.ok, res.reason
        poses.append(res.pose)
    assert torch.equal(poses[0], poses[1]) == (color_weight == 0)
    # without the colour term the render decodes no colour (the cheaper "fine" query)
    uv = valid[:64]
    out, _ = Tracker(cfg, lr=1e-3, seed=0)._render(fitted["field"], target, uv, start)
    assert ("color" in out) == (color_weight > 0)


def test_nan_loss_falls_back_to_motion_model(fitted, monkeypatch):
    cfg, kf = fitted["cfg"], fitted["kf"]
    tracker = Tracker(cfg, lr=3e-3, seed=0)
    guess = perturb_pose(kf.pose, [0.01, 0, 0, 0, 0, 0])
    monkeypatch.setattr(Tracker, "loss", lambda self, *a: torch.tensor(float("nan"),
                                                                      requires_grad=True))
    target = TrackTarget(kf.color, kf.depth, kf.std, kf.intrinsics.matrix_tensor())
    res = tracker.track(fitted["field"], target, guess, lambda n: torch.zeros(n, 2))
    assert not res.ok and res.reason == "nan"
    assert torch.equal(res.pose, guess) and torch.isfinite(res.pose).all()


def test_jump_is_rejected(fitted):
    cfg, kf = copy.deepcopy(fitted["cfg"]), fitted["kf"]
    cfg.tracking.max_translation = 1e-9  # any movement at all counts as a jump
    tracker = Tracker(cfg, lr=5e-2, seed=0)
    target = TrackTarget(kf.color, kf.depth, kf.std, kf.intrinsics.matrix_tensor())
    valid = torch.nonzero(kf.depth > 0)[:, [1, 0]].float()
    guess = perturb_pose(kf.pose, [0.05, 0, 0, 0, 0, 0])
    res = tracker.track(fitted["field"], target, guess, lambda n: valid[:n])
    assert res.reason == "jump" and torch.equal(res.pose, guess)


def test_constant_velocity_repeats_motion():
    a = torch.eye(4, dtype=torch.float64)
    b = perturb_pose(a, [0.1, 0.0, 0.0, 0.0, 0.05, 0.0])
    c = constant_velocity(b, a)
    torch.testing.assert_close(c, perturb_pose(b, [0.1, 0.0, 0.0, 0.0, 0.05, 0.0]))
    assert torch.equal(constant_velocity(b, None), b)


def test_sdf_rays_beyond_rendered_pixels(fitted, fast_cfg):
    """``sdf_rays > n_pixels``: more rays are drawn, only ``n_pixels`` of them are rendered,
    and the SDF term sees all of them (its loss changes with the rays past the prefix)."""
    kf = fitted["kf"]
    cfg = fast_cfg("mapping.n_pixels=64", "mapping.sdf_rays=256", "mapping.sdf_weight=1")
    field = copy.deepcopy(fitted["field"])
    mapper = Mapper(field, cfg, 0)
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
    mapper_b = Mapper(field, cfg, 0)
    _, parts_b = mapper_b.loss(mixed, "color")
    mapper_c = Mapper(field, cfg, 0)
    _, parts_c = mapper_c.loss(rays, "color")
    assert parts_c == parts  # same seed, same rays: deterministic
    assert parts_b["sdf"] != parts["sdf"]
    assert parts_b["depth_fine"] == pytest.approx(parts["depth_fine"], rel=1e-5)
    cfg_off = fast_cfg("mapping.n_pixels=64", "mapping.sdf_rays=256", "mapping.sdf_weight=0")
    assert Mapper(field, cfg_off, 0).rays_per_iter() == 64


def reference_mapping_loss(mapper, rays, stage):
    """Mapper.loss rebuilt from the public parts, decoding render and SDF samples apart (as
    the mapper did before it shared one decoding between them); same random draws."""
    from neslam.render import render_rays, sample_along_rays
    from neslam.render.losses import color_l1, depth_nll_loss, eikonal_loss
    from neslam.slam.mapper import sdf_supervision

    r, m, f = mapper.cfg.render, mapper.cfg.mapping, mapper.field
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


@pytest.mark.parametrize("sdf_rays", [32, 64, 128])  # fewer, as many and more than rendered
@pytest.mark.parametrize("stage", ["mid", "fine", "color"])
def test_shared_decoding_matches_separate_render_and_sdf_terms(fitted, fast_cfg, stage,
                                                               sdf_rays):
    kf = fitted["kf"]
    cfg = fast_cfg("mapping.n_pixels=64", f"mapping.sdf_rays={sdf_rays}")
    field = copy.deepcopy(fitted["field"])
    rays = sample_window_rays([kf], max(64, sdf_rays), torch.Generator().manual_seed(3))
    params = [g.feat for g in field.grids.values()]
    got, _ = Mapper(field, cfg, 5).loss(rays, stage)
    ref = reference_mapping_loss(Mapper(field, cfg, 5), rays, stage)
    torch.testing.assert_close(got, ref, rtol=1e-5, atol=1e-6)
    g_got = torch.autograd.grad(got, params, allow_unused=True)
    g_ref = torch.autograd.grad(ref, params, allow_unused=True)
    for a, b in zip(g_got, g_ref):
        assert (a is None) == (b is None)
        if a is not None:
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-7)


def _toy_track(loss_fn, iters, average, lr, seed=0):
    """Tracker.track on a loss of the pose alone (no map): ``loss_fn(T (4, 4), it)``."""
    from neslam.slam.config import SLAMConfig

    cfg = SLAMConfig()
    cfg.tracking.iters, cfg.tracking.average_iters = iters, average
    cfg.validate()
    tracker = Tracker(cfg, lr=lr, seed=seed)
    calls = iter(range(10**6))
    tracker.loss = lambda field, target, uv, T: loss_fn(T, next(calls))
    target = TrackTarget(torch.zeros(4, 4, 3), torch.ones(4, 4), torch.ones(4, 4), torch.eye(3))
    return tracker.track(None, target, torch.eye(4), lambda n: torch.zeros(n, 2))


def test_average_iters_returns_the_mean_of_the_last_iterates():
    # a constant gradient makes every Adam step -lr, so iterate k sits at -k lr (to within
    # the small rotation steps the translation's coupling through exp(delta) causes)
    lr, n = 1e-3, 8
    a = torch.tensor([1.0, -2.0, 0.5])
    for k, expect in ((0, n), (1, n), (4, (5 + 6 + 7 + 8) / 4), (n, (n + 1) / 2)):
        res = _toy_track(lambda T, it: (a * T[:3, 3]).sum(), n, k, lr)
        assert res.ok, res.reason
        torch.testing.assert_close(res.pose[:3, 3], -lr * expect * a.sign(), rtol=0.02,
                                   atol=0)


def test_average_iters_above_iters_is_refused():
    from neslam.errors import ConfigError
    from neslam.slam.config import SLAMConfig

    cfg = SLAMConfig()
    cfg.tracking.average_iters = cfg.tracking.iters + 1
    with pytest.raises(ConfigError, match="tracking.average_iters"):
        cfg.validate()


@pytest.mark.parametrize("lr_beta", [0.0, 0.005])
def test_lr_beta_alone_decides_whether_beta_moves(fitted, lr_beta):
    cfg = copy.deepcopy(fitted["cfg"])
    cfg.mapping.lr_beta = lr_beta
    field = copy.deepcopy(fitted["field"])
    before = float(field.beta.detach())
    dec_before = [p.detach().clone() for p in field.color_decoder_parameters()]
    Mapper(field, cfg, 0).optimize([fitted["kf"]], 6)  # 3 colour-stage steps
    moved = abs(float(field.beta.detach()) - before)
    assert (moved > 1e-5) if lr_beta > 0 else (moved == 0.0)
    # the colour decoder keeps its own rate either way
    assert any(not torch.equal(a, p) for a, p in zip(dec_before,
                                                     field.color_decoder_parameters()))


def _ba_window(fitted, xi):
    """Frame 0 at its GT pose (the fixed anchor) and a copy of it, as frame 1, moved by ``xi``."""
    import dataclasses

    kf0 = dataclasses.replace(fitted["kf"], pose=fitted["kf"].pose.clone())
    kf1 = dataclasses.replace(fitted["kf"], index=1, pose=perturb_pose(kf0.pose, xi))
    return kf0, kf1


def test_bundle_adjustment_pulls_a_moved_keyframe_back(fitted):
    cfg = copy.deepcopy(fitted["cfg"])
    # 1e-3: at 3e-3 Adam's steps on this 80x60 map overshoot, and a rotation-only offset
    # ended with a 1 cm translation error of its own
    cfg.mapping.pose_lr, cfg.mapping.mid_ratio, cfg.mapping.fine_ratio = 1e-3, 0.0, 0.0
    kf0, kf1 = _ba_window(fitted, [0.015, -0.01, 0.01, 0.008, -0.01, 0.006])
    gt, start = kf0.pose.clone(), kf1.pose.clone()
    mapper = Mapper(copy.deepcopy(fitted["field"]), cfg, 0)
    mapper.optimize([kf0, kf1], 30)
    t0, r0 = pose_error(gt, start)
    t1, r1 = pose_error(gt, kf1.pose)
    # both frames see the same images: the map fitted to frame 0 pulls frame 1 towards it.
    # Rotation comes back by half or more; translation, weakly observed on an 80x60 frame,
    # only by 0-20 %, and how far depends on float rounding (the thread count, the order of
    # the tests before this one), so only its direction is asserted
    assert t1 < t0 and r1 < 0.7 * r0, (t0, t1, r0, r1)
    assert torch.equal(kf0.pose, gt)  # frame 0 anchors the map and never moves
    assert list(mapper.refined) == [1] and mapper.ba.updates == 1
    assert torch.equal(mapper.refined[1], kf1.pose)
    assert mapper.ba.shift_m > 0 and mapper.ba.shift_deg > 0


def test_without_pose_lr_mapping_leaves_poses_and_rays_alone(fitted):
    cfg = copy.deepcopy(fitted["cfg"])
    cfg.mapping.mid_ratio, cfg.mapping.fine_ratio = 0.0, 0.0
    kf0, kf1 = _ba_window(fitted, [0.015, -0.01, 0.01, 0.008, -0.01, 0.006])
    start = kf1.pose.clone()
    mapper = Mapper(copy.deepcopy(fitted["field"]), cfg, 0)
    mapper.optimize([kf0, kf1], 4)
    assert torch.equal(kf1.pose, start) and mapper.refined == {}
    # the poses argument builds the same rays as the keyframes' own poses
    poses = torch.stack([kf0.pose, kf1.pose])
    a = sample_window_rays([kf0, kf1], 64, torch.Generator().manual_seed(3))
    b = sample_window_rays([kf0, kf1], 64, torch.Generator().manual_seed(3), poses=poses)
    torch.testing.assert_close(a.origins, b.origins, rtol=0, atol=0)
    torch.testing.assert_close(a.dirs, b.dirs, rtol=0, atol=0)


def test_bad_pose_lr_is_refused():
    from neslam.errors import ConfigError
    from neslam.slam.config import load_config

    with pytest.raises(ConfigError, match="mapping.pose_lr"):
        load_config(None, ["mapping.pose_lr=-0.001"])


def test_adam_step_matches_torch_adam_and_carries_its_moments():
    from neslam.slam.bundle_adjustment import adam_step

    torch.manual_seed(0)
    grads = torch.randn(7, 3, 6, dtype=torch.float64)
    x = torch.zeros(3, 6, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.Adam([x], lr=1e-3)
    mine = torch.zeros(3, 6, dtype=torch.float64)
    moments = [torch.zeros(3, 6, dtype=torch.float64), torch.zeros(3, 6, dtype=torch.float64),
               torch.zeros(3, dtype=torch.float64)]
    for g in grads:
        x.grad = g.clone()
        opt.step()
        mine -= adam_step(moments, g, 1e-3)
    torch.testing.assert_close(mine, x.detach(), rtol=1e-6, atol=1e-12)
    assert moments[2].tolist() == [7.0, 7.0, 7.0]
    # a fresh optimiser steps by lr x sign(grad); carried moments of a gradient that keeps
    # flipping sign step by much less
    flip = [torch.zeros(1, 6, dtype=torch.float64), torch.zeros(1, 6, dtype=torch.float64),
            torch.zeros(1, dtype=torch.float64)]
    for k in range(20):
        step = adam_step(flip, torch.full((1, 6), (-1.0) ** k, dtype=torch.float64), 1e-3)
    assert float(step.abs().max()) < 0.3e-3
    fresh = [torch.zeros(1, 6, dtype=torch.float64), torch.zeros(1, 6, dtype=torch.float64),
             torch.zeros(1, dtype=torch.float64)]
    torch.testing.assert_close(adam_step(fresh, torch.full((1, 6), -5.0, dtype=torch.float64),
                                         1e-3), torch.full((1, 6), -1e-3, dtype=torch.float64))


def test_a_mapping_call_that_leaves_the_map_non_finite_is_rolled_back(fitted, monkeypatch):
    field = copy.deepcopy(fitted["field"])
    mapper = Mapper(field, fitted["cfg"], 0)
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
    mapper = Mapper(field, fitted["cfg"], 0)
    before = {k: v.detach().clone() for k, v in field.state_dict().items()}
    monkeypatch.setattr(Mapper, "_loss", lambda self, rays, stage, with_pose=False, holes=None: (
        torch.tensor(float("nan"), requires_grad=True), {}, None))
    parts = mapper.optimize([fitted["kf"]], 4)
    assert parts["skipped_nonfinite"] == 4 and not parts["rolled_back"]
    for k, v in field.state_dict().items():
        torch.testing.assert_close(v, before[k], rtol=0, atol=0)


def test_constant_velocity_scales_the_motion_across_dropped_frames():
    from neslam.slam.tracker import interval_ratio

    a = torch.eye(4, dtype=torch.float64)
    b = perturb_pose(a, [0.02, 0.01, 0.0, 0.03, 0.0, 0.01])
    # twice the interval: the last motion twice (a constant twist), not once
    torch.testing.assert_close(constant_velocity(b, a, 2.0),
                               constant_velocity(constant_velocity(b, a), b))
    # half the interval (the frame after a gap): half the motion, composed twice is once
    half = constant_velocity(b, a, 0.5)
    torch.testing.assert_close(constant_velocity(half, b), constant_velocity(b, a))
    # ordinary jitter of the frame rate leaves the guess exactly as it was
    assert torch.equal(constant_velocity(b, a, 1.3), constant_velocity(b, a))
    assert interval_ratio([0.0, 0.033, 0.099]) == pytest.approx(2.0)
    assert interval_ratio([0.0, 0.0, 0.1]) == 1.0 and interval_ratio([0.1, 0.2]) == 1.0

