"""The final global mapping pass (``mapping.final_*``): what it trains, on what, and that it
leaves the trajectory alone."""

import copy

import numpy as np
import pytest
import torch

from neslam.data import open_dataset, read_tum_trajectory
from neslam.slam import NeSLAM
from neslam.slam.checkpoint import SavedRun
from neslam.slam.keyframes import frame_points
from neslam.slam.mapper import Mapper


@pytest.fixture(scope="module")
def two_keyframes(tiny_room, fast_cfg):
    """A map fitted to frame 0 and the keyframes of frames 0 and 4 at their GT poses."""
    torch.set_num_threads(1)
    cfg = fast_cfg()
    ds = open_dataset(tiny_room)
    slam = NeSLAM(cfg)
    slam._gen_kf = torch.Generator().manual_seed(0)
    kfs = [slam._prepare(ds[i], torch.from_numpy(ds[i].pose)) for i in (0, 4)]
    field = slam._make_field(frame_points(kfs[0], 2048, slam._gen_kf), kfs[0].pose)
    Mapper.from_config(field, cfg, 0).optimize(kfs[:1], 10)
    return cfg, field, kfs


def _spy(monkeypatch):
    calls = []
    real = Mapper._loss

    def spy(self, rays, stage, *rest):
        calls.append((stage, len(rays), self.mapping.n_pixels))
        return real(self, rays, stage, *rest)

    monkeypatch.setattr(Mapper, "_loss", spy)
    return calls


def test_final_pass_is_all_colour_stage_at_its_own_batch_and_leaves_the_stats(
        two_keyframes, fast_cfg, monkeypatch):
    _, field, kfs = two_keyframes
    cfg = fast_cfg("mapping.final_pixels=384", "mapping.n_pixels=128", "mapping.sdf_rays=256",
                   "mapping.final_threads=1")
    mapper = Mapper.from_config(copy.deepcopy(field), cfg, 0)
    calls = _spy(monkeypatch)
    mapper.optimize(kfs, 4, final=True)
    # sdf_rays scale with the batch: 256 * 384 / 128 = 768 rays drawn, 384 of them rendered
    assert calls == [("color", 768, 384)] * 4
    assert mapper.mapping is cfg.mapping and mapper.stats.iters == 0 and mapper.stats.calls == 0
    calls.clear()
    two = fast_cfg("mapping.final_pixels=384", "mapping.n_pixels=128", "mapping.sdf_rays=256",
                   "mapping.final_threads=2")
    Mapper.from_config(copy.deepcopy(field), two, 0).optimize(kfs, 4, final=True)
    assert calls == [("color", 384, 192)] * 8  # each thread half of each batch
    calls.clear()
    mapper.optimize(kfs, 5)  # a window call: the usual stages and batch, counted
    assert [c[0] for c in calls] == ["mid", "mid", "fine", "color", "color"]
    assert {c[1:] for c in calls} == {(256, 128)}
    assert mapper.stats.iters == 5


def test_a_threaded_window_call_splits_every_stage_unless_poses_move(
        two_keyframes, fast_cfg, monkeypatch):
    """``optimize(threads=2)`` (the first frame's call): each stage's batch in halves, the
    stats counted as a window call; with bundle adjustment over a window that may move, one
    thread (the split pass has no pose gradient)."""
    _, field, kfs = two_keyframes
    cfg = fast_cfg("mapping.n_pixels=128", "mapping.sdf_rays=256")
    mapper = Mapper.from_config(copy.deepcopy(field), cfg, 0)
    calls = _spy(monkeypatch)
    mapper.optimize(kfs, 5, threads=2)
    assert [c[0] for c in calls] == ["mid"] * 4 + ["fine"] * 2 + ["color"] * 4
    assert {c[1:] for c in calls} == {(128, 64)}
    assert mapper.stats.iters == 5 and mapper.stats.calls == 1
    calls.clear()
    ba = Mapper.from_config(copy.deepcopy(field), fast_cfg("mapping.n_pixels=128",
                                                           "mapping.sdf_rays=256",
                                                           "mapping.pose_lr=0.001"), 0)
    assert any(ba.ba.movable(kfs))
    ba.optimize(kfs, 5, threads=2)
    assert {c[1:] for c in calls} == {(256, 128)} and len(calls) == 5


@pytest.mark.parametrize("geometry_lr", [0.0, 0.1])
def test_final_pass_scales_only_the_geometry_grids_lr(two_keyframes, fast_cfg, geometry_lr):
    _, field, kfs = two_keyframes
    cfg = fast_cfg(f"mapping.final_geometry_lr={geometry_lr}")
    f = copy.deepcopy(field)
    before = {k: f.grids[k].feat.detach().clone() for k in ("coarse", "mid", "fine", "color")}
    Mapper.from_config(f, cfg, 0).optimize(kfs, 3, final=True)
    moved = {k: float((f.grids[k].feat.detach() - v).abs().max()) for k, v in before.items()}
    assert moved["color"] > 0
    if geometry_lr == 0:
        assert moved["mid"] == moved["fine"] == moved["coarse"] == 0
    else:
        assert moved["mid"] > 0 and moved["fine"] > 0
        # the first Adam steps are ~lr each, so the scale shows in the largest move
        assert moved["fine"] < 0.5 * cfg.mapping.lr_fine


def test_a_run_with_the_final_pass_keeps_its_trajectory_and_changes_its_map(
        tiny_room, fast_cfg, tmp_path):
    ds = open_dataset(tiny_room, max_frames=6)
    runs = {}
    for n in (0, 2):
        out = tmp_path / f"final{n}"
        metrics = NeSLAM(fast_cfg("mode=sequential", f"mapping.final_iters={n}")).run(ds, out)
        runs[n] = out, metrics
    (a, m0), (b, m6) = runs[0], runs[2]
    np.testing.assert_array_equal(read_tum_trajectory(a / "trajectory.txt")[1],
                                  read_tum_trajectory(b / "trajectory.txt")[1])
    assert m0["timing"]["final_mapping_s"] == 0 < m6["timing"]["final_mapping_s"]
    assert m6["timing"]["mapping_calls"] == m0["timing"]["mapping_calls"]
    # final_iters is per keyframe: 2 x the run's keyframes
    assert m6["mapping"]["final_iters"] == 2 * m6["mapping"]["keyframes"] > 0
    assert m0["mapping"]["final_iters"] == 0
    fa, fb = SavedRun(a).field, SavedRun(b).field  # the checkpoint holds the refined map
    assert not torch.equal(fa.grids["color"].feat, fb.grids["color"].feat)


def test_split_gradients_are_the_mean_of_the_parts_computed_one_by_one(two_keyframes, fast_cfg):
    from concurrent.futures import ThreadPoolExecutor

    from neslam.slam.mapper import sample_window_rays

    _, field, kfs = two_keyframes
    cfg = fast_cfg("mapping.final_pixels=512")
    f = copy.deepcopy(field)
    mapper = Mapper.from_config(f, cfg, 0)
    params = [f.grids[k].feat for k in ("coarse", "mid", "fine", "color")] + \
        f.color_decoder_parameters()
    rays = sample_window_rays(kfs, 512, torch.Generator().manual_seed(3))
    with ThreadPoolExecutor(2) as pool:
        loss, _, grads = mapper._split_grads(mapper._split_workers(2), pool, rays, None, params)
    mapper.gen_cpu.manual_seed(0)  # the same worker seeds again, then the parts in turn
    ref_loss, ref = 0.0, [torch.zeros_like(p) for p in params]
    for j, w in enumerate(mapper._split_workers(2)):
        part_loss, _, _ = w._loss(rays.rows(slice(256 * j, 256 * (j + 1))), "color")
        ref_loss = ref_loss + part_loss.detach() / 2
        for r, g in zip(ref, torch.autograd.grad(part_loss, params, allow_unused=True)):
            if g is not None:
                r += g / 2
    torch.testing.assert_close(loss, ref_loss)
    for g, r in zip(grads, ref):
        torch.testing.assert_close(g if g is not None else torch.zeros_like(r), r)
    assert sum(float(g.abs().sum()) for g in grads if g is not None) > 0


def test_final_pass_gives_the_same_map_twice(two_keyframes, fast_cfg):
    _, field, kfs = two_keyframes
    maps = []
    for _ in range(2):
        f = copy.deepcopy(field)
        Mapper.from_config(f, fast_cfg("mapping.final_threads=2"), 7).optimize(kfs, 3, final=True)
        maps.append(torch.cat([p.detach().reshape(-1) for p in f.parameters()]))
    assert torch.equal(maps[0], maps[1])


@pytest.mark.parametrize("hole_rays", [0, 64])
def test_final_pass_draws_its_own_hole_rays(two_keyframes, fast_cfg, monkeypatch, hole_rays):
    from neslam.slam.keyframes import Keyframe

    _, field, kfs = two_keyframes
    kf = kfs[1]
    depth = kf.depth.clone()
    depth[:, :20] = 0  # a band without depth, as a TUM frame's black screens
    holed = Keyframe(kf.index, kf.timestamp, kf.color, depth, kf.std * (depth > 0), kf.pose,
                     kf.intrinsics)
    sizes = []
    real = Mapper._hole_loss
    monkeypatch.setattr(Mapper, "_hole_loss",
                        lambda self, holes: sizes.append(len(holes)) or real(self, holes))
    cfg = fast_cfg(f"mapping.final_hole_rays={hole_rays}", "mapping.hole_rays=0")
    mapper = Mapper.from_config(copy.deepcopy(field), cfg, 0)
    mapper.optimize([kfs[0], holed], 3)  # window calls keep mapping.hole_rays (0)
    assert sizes == []
    mapper.optimize([kfs[0], holed], 3, final=True)
    assert sizes == ([hole_rays // 2] * 6 if hole_rays else [])  # halves, one per thread
