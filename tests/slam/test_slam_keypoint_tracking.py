"""Keypoint tracking: patches, the ICP term through the geometry layer, the front end, a run."""

import json
import math

import numpy as np
import pytest
import torch

from neslam.data import open_dataset, read_tum_trajectory
from neslam.errors import ConfigError
from neslam.geometry import pose_inverse, project, se3_log, transform_points, unproject
from neslam.slam import NeSLAM
from neslam.slam.config import load_config
from neslam.slam.keypoint_tracking import KeypointFrontend
from neslam.slam.motion import perturb_pose
from neslam.slam.pose_losses import KeypointTerm, expand_patches, patch_offsets
from neslam.slam.tracker import Tracker, TrackTarget

K = torch.tensor([[100.0, 0, 40], [0, 100.0, 30], [0, 0, 1]])


def test_patch_offsets_cover_the_square_centre_first():
    off = patch_offsets(3)
    assert off.shape == (9, 2) and torch.equal(off[0], torch.zeros(2))
    assert {tuple(o) for o in off.long().tolist()} == {(u, v) for u in (-1, 0, 1)
                                                       for v in (-1, 0, 1)}


def test_expand_patches_clamps_to_the_image():
    uv = torch.tensor([[0.0, 0.0], [10.2, 5.7]])
    px = expand_patches(uv, 3, width=20, height=8)
    assert px.shape == (18, 2)
    assert px[:, 0].min() >= 0 and px[:, 0].max() <= 19 and px[:, 1].max() <= 7
    torch.testing.assert_close(px[9], torch.tensor([10.0, 6.0]))  # centre, rounded
    assert torch.equal(px[9:].round(), px[9:])


def scene(n=60, seed=0):
    """Keypoints of a previous view (identity pose) with depth, and a true current pose."""
    g = torch.Generator().manual_seed(seed)
    uv = torch.rand(n, 2, generator=g) * torch.tensor([70.0, 50.0]) + 5
    depth = 1.0 + torch.rand(n, generator=g)
    T_true = perturb_pose(torch.eye(4), [0.03, -0.02, 0.01, 0.02, -0.01, 0.015])
    pts = unproject(uv, depth[:, None], K)
    cur_uv = project(transform_points(pose_inverse(T_true), pts), K)
    return uv, depth, T_true, cur_uv


def icp_target(uv, depth, cur_uv, desc_prev=None, desc_cur=None):
    # distinct descriptors, equal for the two views of one point
    d = torch.nn.functional.normalize(torch.randn(len(uv), 16, generator=torch.Generator()
                                                  .manual_seed(5)), dim=1)
    term = KeypointTerm(uv, depth, d if desc_prev is None else desc_prev, torch.eye(4),
                        cur_uv, d[: len(cur_uv)] if desc_cur is None else desc_cur)
    z = torch.zeros(60, 80)
    return TrackTarget(torch.zeros(60, 80, 3), z, z, K, keypoints=uv, icp=term)


def test_icp_term_is_zero_at_truth_and_pulls_the_pose_there():
    uv, depth, T_true, cur_uv = scene()
    tracker = Tracker.from_config(load_config(None, ["tracking.icp_max_px=50"]), lr=1e-2)
    tgt = icp_target(uv, depth, cur_uv)
    assert float(tracker.icp_loss(tgt, T_true)) < 1e-3
    # Adam on L_ICP alone, from a perturbed start: the pose error shrinks several-fold
    from neslam.geometry import PoseParameter

    start = perturb_pose(T_true, [0.01, 0.01, -0.01, -0.01, 0.01, 0.005])
    p = PoseParameter(start.clone())
    opt = torch.optim.Adam([p.delta], lr=2e-3)
    for _ in range(150):
        opt.zero_grad()
        tracker.icp_loss(tgt, p()[0]).backward()
        opt.step()

    def err(T):
        xi = se3_log((pose_inverse(T_true) @ T)[None].double())[0]
        return float(xi[:3].norm()), math.degrees(float(xi[3:].norm()))

    (t0, r0), (t1, r1) = err(start), err(p()[0].detach())
    assert t1 < 0.3 * t0 and r1 < 0.3 * r0, (t0, t1, r0, r1)


def test_icp_gradient_matches_finite_differences():
    uv, depth, T_true, cur_uv = scene(seed=1)
    tracker = Tracker.from_config(load_config(None, ["tracking.icp_max_px=50"]), lr=1e-2)
    tgt = icp_target(uv, depth, cur_uv)
    from neslam.geometry import se3_exp

    base = perturb_pose(T_true, [0.005, 0, 0.004, 0.003, 0, -0.002]).double()
    tgt.K = K.double()
    xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    f = lambda x: tracker.icp_loss(tgt, base @ se3_exp(x[None])[0])  # noqa: E731
    (g,) = torch.autograd.grad(f(xi), xi)
    eps = 1e-6
    fd = torch.stack([(f(eps * e) - f(-eps * e)) / (2 * eps) for e in torch.eye(6).double()])
    torch.testing.assert_close(g, fd.detach(), atol=1e-3, rtol=1e-3)


def test_icp_radius_match_prefers_the_descriptor_over_the_nearest_pixel():
    from neslam.nets.keypoint_matching import keypoint_icp_loss

    prev = torch.tensor([[40.0, 30.0]])
    cur = torch.tensor([[42.0, 30.0], [50.0, 30.0]])  # nearest is the wrong one
    dp = torch.tensor([[0.0, 1.0]])
    dc = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    args = (prev, torch.tensor([1.0]), cur, torch.eye(4), K)
    assert float(keypoint_icp_loss(*args)) == pytest.approx(2.0)
    assert float(keypoint_icp_loss(*args, desc_prev=dp, desc_cur=dc, radius=20)) == \
        pytest.approx(10.0)
    # within 5 px only the dissimilar one: the descriptor check rejects the pair
    assert float(keypoint_icp_loss(*args, desc_prev=dp, desc_cur=dc, radius=5,
                                   min_similarity=0.5)) == 0.0


def test_icp_descriptor_check_drops_disagreeing_pairs():
    uv, depth, T_true, cur_uv = scene()
    cfg = load_config(None, ["tracking.icp_max_px=50", "tracking.icp_min_similarity=0.5"])
    tracker = Tracker.from_config(cfg, lr=1e-2)
    a = torch.tensor([[1.0, 0, 0, 0]]).repeat(len(uv), 1)
    b = torch.tensor([[0.0, 1, 0, 0]]).repeat(len(uv), 1)
    off = perturb_pose(T_true, [0.01, 0, 0, 0, 0, 0])
    agree = float(tracker.icp_loss(icp_target(uv, depth, cur_uv, a, a), off))
    disagree = float(tracker.icp_loss(icp_target(uv, depth, cur_uv, a, b), off))
    assert agree > 0.1 and disagree == 0.0


@pytest.mark.parametrize("key,value", [("tracking.selector", "sift"),
                                       ("tracking.patch_size", 4),
                                       ("tracking.lr_decay", 0.0),
                                       ("refine.scale", 1.5),
                                       ("tracking.min_keypoints", 1000),
                                       ("tracking.icp_keyframes", -1),
                                       ("tracking.keypoint_max_depth_step", -0.1),
                                       ("tracking.keypoint_grid", -2),
                                       ("tracking.keypoint_lr_scale", 0.0),
                                       ("refine.render_passes", 0)])
def test_bad_keypoint_config_names_the_field(key, value):
    with pytest.raises(ConfigError, match=key):
        load_config(None, [f"{key}={value}"])


def test_keypoint_mode_steps_at_its_own_lr():
    # one Adam step moves every se(3) coordinate by the lr: keypoint targets by
    # lr x keypoint_lr_scale, random-pixel targets (and fallbacks) by the lr itself
    cfg = load_config(None, ["tracking.iters=1", "tracking.keypoint_lr_scale=3"])
    tracker = Tracker.from_config(cfg, lr=1e-3)
    goal = perturb_pose(torch.eye(4), [0.1, -0.1, 0.1, 0.1, -0.1, 0.1])
    tracker.loss = lambda field, target, uv, T: ((T - goal) ** 2).sum()
    z = torch.zeros(60, 80)
    rgb, kps = torch.zeros(60, 80, 3), torch.full((4, 2), 30.0)
    targets = {"kp": TrackTarget(rgb, z, z, K, keypoints=kps), "random": TrackTarget(rgb, z, z, K)}
    steps = {}
    for name, tgt in targets.items():
        res = tracker.track(None, tgt, torch.eye(4), lambda n: torch.zeros(n, 2))
        assert res.ok
        steps[name] = se3_log(res.pose[None].double())[0].abs()
    torch.testing.assert_close(steps["random"], torch.full((6,), 1e-3).double(), rtol=1e-3,
                               atol=0)
    torch.testing.assert_close(steps["kp"], torch.full((6,), 3e-3).double(), rtol=1e-3, atol=0)


def test_frontend_detects_with_depth_and_falls_back_without_texture(tiny_room):
    cfg = load_config(None, ["tracking.n_keypoints=20", "tracking.min_keypoints=5"])
    fe = KeypointFrontend.from_config(cfg)
    frame = open_dataset(tiny_room)[0]
    color = torch.from_numpy(frame.color).float()
    depth = torch.from_numpy(frame.depth).float()
    det = fe.detect(color, depth)
    assert 0 < det.track_uv.shape[0] <= 20
    d_at = depth[det.track_uv[:, 1].long(), det.track_uv[:, 0].long()]
    assert (d_at > 0).all()
    kps, icp = fe.target_parts(det, 0)
    assert kps is not None and icp is None  # no previous frame yet
    fe.remember(det, torch.eye(4))
    flat = fe.detect(torch.full_like(color, 0.5), depth)
    kps, icp = fe.target_parts(flat, 1)
    assert kps is None and fe.fallbacks == [1]


@pytest.fixture(scope="module")
def kp_run(tiny_room, fast_cfg, tmp_path_factory):
    out = tmp_path_factory.mktemp("kp") / "run"
    ds = open_dataset(tiny_room, max_frames=5)
    cfg = fast_cfg("tracking.selector=keypoints", "tracking.n_keypoints=16",
                   "tracking.min_keypoints=4", "refine.every=1", "refine.views=1",
                   "refine.steps=1", "output.mesh=false", "output.n_renders=0")
    return out, NeSLAM(cfg).run(ds, out), ds, cfg


def test_keypoint_run_tracks_refines_and_reports(kp_run):
    out, metrics, ds, _ = kp_run
    _, poses = read_tum_trajectory(out / "trajectory.txt")
    assert len(poses) == len(ds) and np.isfinite(poses).all()
    kp = json.loads((out / "metrics.json").read_text())["tracking"]["keypoints"]
    assert metrics["tracking"]["selector"] == "keypoints"
    assert kp["refinements"] >= 2 and kp["refine_s"] > 0 and kp["detect_s"] > 0
    assert np.isfinite(kp["refine_loss_last"]).all()
    from neslam.nets import KeypointNet

    refined = KeypointNet.load(out / "keypoint_net_refined.pt")
    shipped = KeypointNet.from_pretrained()
    diff = [float((a - b).detach().abs().max()) for a, b in zip(refined.parameters(),
                                                      shipped.parameters())]
    assert max(diff) > 0 and refined.meta["refinements"] == kp["refinements"]


def test_keypoint_run_is_deterministic(kp_run, tmp_path):
    out, _, ds, cfg = kp_run
    NeSLAM(cfg).run(ds, tmp_path / "again")
    a = read_tum_trajectory(out / "trajectory.txt")[1]
    b = read_tum_trajectory(tmp_path / "again" / "trajectory.txt")[1]
    np.testing.assert_array_equal(a, b)


def test_icp_trim_keeps_the_smallest_errors():
    from neslam.nets.keypoint_matching import keypoint_icp_loss

    prev = torch.tensor([[10.0, 10.0], [30.0, 10.0], [50.0, 10.0], [70.0, 10.0]])
    cur = prev + torch.tensor([[1.0, 0], [2.0, 0], [3.0, 0], [9.0, 0]])
    args = (prev, torch.ones(4), cur, torch.eye(4), K)
    assert float(keypoint_icp_loss(*args)) == pytest.approx(15 / 4)
    assert float(keypoint_icp_loss(*args, trim=0.5)) == pytest.approx(1.5)


class Degraded:
    """Frames of a dataset with one frame made textureless and one frame dropped."""

    def __init__(self, base, flat: int, drop: int):
        self.base, self.flat = base, flat
        self.keep = [i for i in range(len(base)) if i != drop]
        self.root = base.root

    def __len__(self):
        return len(self.keep)

    def __getitem__(self, k):
        from neslam.data.frame import RGBDFrame

        f = self.base[self.keep[k]]
        color = np.full_like(f.color, 0.5) if self.keep[k] == self.flat else f.color
        return RGBDFrame(color, f.depth, f.intrinsics, f.pose, f.timestamp, k, f.depth_clean)

    @property
    def intrinsics(self):
        return self.base.intrinsics

    def timestamps(self):
        return self.base.timestamps()[self.keep]

    def gt_poses(self):
        return self.base.gt_poses()[self.keep]


@pytest.mark.parametrize("solver", ["adam", "gauss_newton"])
def test_textureless_and_dropped_frames_fall_back_and_keep_running(tiny_room, fast_cfg,
                                                                   tmp_path, solver):
    ds = Degraded(open_dataset(tiny_room, max_frames=7), flat=4, drop=2)
    cfg = fast_cfg("tracking.selector=keypoints", "tracking.n_keypoints=16",
                   "tracking.min_keypoints=4", "refine.enabled=false", "output.mesh=false",
                   "output.n_renders=0", f"tracking.keypoint_solver={solver}")
    m = NeSLAM(cfg).run(ds, tmp_path / "r")
    _, poses = read_tum_trajectory(tmp_path / "r" / "trajectory.txt")
    assert len(poses) == len(ds) and np.isfinite(poses).all()
    kp = m["tracking"]["keypoints"]
    assert 3 in kp["fallback_frames"]  # the flat frame (index 3 after the drop)
    assert "random pixels used" in (tmp_path / "r" / "log.txt").read_text()


def test_match_projections_skips_current_keypoints_marked_invalid():
    from neslam.nets.keypoint_matching import match_projections

    proj = torch.tensor([[40.0, 30.0]])
    cur = torch.tensor([[41.0, 30.0], [45.0, 30.0]])
    dp = torch.tensor([[1.0, 0.0]])
    dc = torch.tensor([[1.0, 0.0], [0.8, 0.6]])
    j, ok = match_projections(proj, cur, dp, dc, radius=10)
    assert int(j[0]) == 0 and bool(ok[0])
    j, ok = match_projections(proj, cur, dp, dc, radius=10, cur_valid=torch.tensor([False, True]))
    assert int(j[0]) == 1 and bool(ok[0])
    _, ok = match_projections(proj, cur, dp, dc, radius=10, min_similarity=0.9,
                              cur_valid=torch.tensor([False, True]))
    assert not bool(ok[0])
    # -1 is the lowest cosine there is: the check is off, even for opposite descriptors
    _, ok = match_projections(proj, cur, dp, -dc, radius=10, min_similarity=-1)
    assert bool(ok[0])
    _, ok = match_projections(proj, cur, dp, -dc, radius=10, min_similarity=-0.5)
    assert not bool(ok[0])


def _det(uv, depth, desc):
    from neslam.slam.keypoint_tracking import Detections

    return Detections(uv, desc, depth, uv)


def test_keyframe_references_pick_the_keyframes_that_see_the_view():
    uv, depth, T_true, cur_uv = scene()
    desc = torch.nn.functional.normalize(torch.randn(len(uv), 16, generator=torch.Generator()
                                                     .manual_seed(5)), dim=1)
    cfg = load_config(None, ["tracking.icp_keyframes=2", "tracking.min_keypoints=5",
                             "refine.enabled=false"])
    fe = KeypointFrontend.from_config(cfg)
    # keyframe 0 saw the scene from the identity pose, keyframe 5 looked the other way,
    # keyframe 10 is the previous frame (it has its own term)
    away = perturb_pose(torch.eye(4), [0, 0, 0, 0, math.pi, 0])
    kf0 = _det(uv, depth, desc)
    fe.remember_keyframe(kf0, torch.eye(4), 0)
    fe.remember_keyframe(kf0, away, 5)
    fe.remember_keyframe(kf0, torch.eye(4), 10)
    fe.remember(kf0, torch.eye(4), 10)
    cur = _det(cur_uv, depth, desc)
    refs = fe.reference_terms(cur, T_true, K, 80, 60)
    assert len(refs) == 1 and fe.reference_counts == [1]
    assert torch.equal(refs[0].prev_pose, torch.eye(4)) and refs[0].cur_uv is cur.uv
    assert fe.reference_terms(cur, T_true, K, 80, 60) and fe.summary()[
        "icp_keyframe_terms_mean"] == 1.0
    off = KeypointFrontend.from_config(
        load_config(None, ["refine.enabled=false", "tracking.icp_keyframes=0"]))
    off.remember_keyframe(kf0, torch.eye(4), 0)
    assert off.reference_terms(cur, T_true, K, 80, 60) == []  # icp_keyframes = 0: none


def test_keyframe_reference_term_corrects_a_drifted_previous_pose():
    # the previous frame's pose has drifted (its term's minimum is off the truth); an
    # undrifted keyframe's term added beside it pulls the joint minimum back toward the truth
    from neslam.geometry import PoseParameter

    uv, depth, T_true, cur_uv = scene()
    tracker = Tracker.from_config(
        load_config(None, ["tracking.icp_max_px=50", "tracking.icp_trim=1"]), lr=1e-2)
    drift = perturb_pose(torch.eye(4), [0.02, 0, 0, 0, 0.01, 0])
    tgt = icp_target(uv, depth, cur_uv)
    tgt.icp.prev_pose = drift
    ref = KeypointTerm(uv, depth, tgt.icp.prev_desc, torch.eye(4), cur_uv, tgt.icp.cur_desc)

    def solve(refs):
        p = PoseParameter(T_true.clone())
        opt = torch.optim.Adam([p.delta], lr=1e-3)
        for _ in range(200):
            opt.zero_grad()
            T = p()[0]
            loss = tracker.icp_loss(tgt, T) + sum(tracker.icp_loss(tgt, T, r) for r in refs)
            loss.backward()
            opt.step()
        return float(torch.linalg.norm(p()[0][:3, 3].detach() - T_true[:3, 3]))

    alone, joint = solve([]), solve([ref])
    assert alone > 0.01  # the drifted term alone follows the drift (2 cm)
    assert joint < 0.6 * alone
    assert float(tracker.icp_loss(tgt, T_true, ref)) < 1e-3  # the reference is exact


def test_run_with_keyframe_references_uses_them(tiny_room, fast_cfg, tmp_path):
    ds = open_dataset(tiny_room, max_frames=5)
    cfg = fast_cfg("tracking.selector=keypoints", "tracking.n_keypoints=16",
                   "tracking.min_keypoints=4", "tracking.icp_keyframes=2",
                   "mapping.keyframe_every=1", "refine.enabled=false", "output.mesh=false",
                   "output.n_renders=0")
    metrics = NeSLAM(cfg).run(ds, tmp_path / "run")
    kp = metrics["tracking"]["keypoints"]
    assert kp["icp_keyframe_terms_mean"] > 0
    _, poses = read_tum_trajectory(tmp_path / "run" / "trajectory.txt")
    assert len(poses) == len(ds) and np.isfinite(poses).all()


def test_tracking_keypoints_skip_depth_edges_and_spread_over_the_grid():
    from neslam.slam.keypoint_tracking import select_tracking_keypoints

    depth = torch.ones(60, 80)
    depth[:, 40:] = 2.0  # a depth step at column 40
    depth[50:, :10] = 0.0  # a hole
    # score order: two on the edge, one beside the hole, then two in the left half, one right
    uv = torch.tensor([[40.0, 20.0], [39.0, 30.0], [5.0, 49.0], [10.0, 10.0], [20.0, 12.0],
                       [60.0, 40.0]])
    assert select_tracking_keypoints(uv, depth, 10, 3).tolist() == [0, 1, 2, 3, 4, 5]
    assert select_tracking_keypoints(uv, depth, 10, 3, max_depth_step=0.05).tolist() \
        == [3, 4, 5]
    assert select_tracking_keypoints(uv, depth, 2, 3, max_depth_step=0.05).tolist() == [3, 4]
    # a 2 x 2 grid: the best of each occupied cell first (3 top-left, 5 bottom-right), then 4
    assert select_tracking_keypoints(uv, depth, 2, 3, 0.05, grid=2).tolist() == [3, 5]
    assert select_tracking_keypoints(uv, depth, 3, 3, 0.05, grid=2).tolist() == [3, 5, 4]
    # the caller's depth at the keypoints is used as given (no depth there: none qualifies)
    from neslam.nets.keypoint_matching import sample_depth_nearest

    d_uv = sample_depth_nearest(depth, uv)
    assert select_tracking_keypoints(uv, depth, 10, 3, 0.05, uv_depth=d_uv).tolist() == [3, 4, 5]
    assert select_tracking_keypoints(uv, depth, 10, 3, uv_depth=torch.zeros(6)).numel() == 0
    # the brute-force check of the patch rule on random detections
    g = torch.Generator().manual_seed(0)
    d = 1 + (torch.rand(60, 80, generator=g) > 0.9).float() * torch.rand(60, 80, generator=g)
    pts = torch.rand(40, 2, generator=g) * torch.tensor([76.0, 56.0]) + 2
    got = set(select_tracking_keypoints(pts, d, 40, 3, max_depth_step=0.1).tolist())
    want = {i for i, (u, v) in enumerate(pts.round().long().tolist())
            if (d[v - 1:v + 2, u - 1:u + 2] - d[v, u]).abs().max() <= 0.1}
    assert got == want


@pytest.mark.parametrize("prior, want_calls", [("velocity", True), ("odometry", False)])
def test_keypoint_fit_starts_tracking_only_without_an_odometry_guess(tiny_room, fast_cfg,
                                                                     tmp_path, monkeypatch,
                                                                     prior, want_calls):
    calls = []
    real = KeypointFrontend.initial_guess

    def spy(self, *a, **kw):
        calls.append(1)
        return real(self, *a, **kw)

    monkeypatch.setattr(KeypointFrontend, "initial_guess", spy)
    ds = open_dataset(tiny_room, max_frames=4)
    cfg = fast_cfg("tracking.selector=keypoints", "tracking.n_keypoints=16",
                   "tracking.min_keypoints=4", f"tracking.motion_prior={prior}",
                   "refine.enabled=false", "output.mesh=false", "output.n_renders=0")
    metrics = NeSLAM(cfg).run(ds, tmp_path / "run")
    assert bool(calls) == want_calls
    if prior == "odometry":
        assert not metrics["tracking"]["odometry_failed_frames"]


def test_icp_pairs_are_the_kept_pairs_in_the_current_camera():
    from neslam.geometry import unproject
    from neslam.nets.keypoint_matching import keypoint_icp_pairs

    prev = torch.tensor([[10.0, 10.0], [30.0, 10.0], [50.0, 10.0], [70.0, 10.0]])
    cur = prev + torch.tensor([[1.0, 0], [2.0, 0], [3.0, 0], [9.0, 0]])
    pts, tgt = keypoint_icp_pairs(prev, torch.full((4,), 2.0), cur, torch.eye(4), K, trim=0.5)
    assert torch.allclose(pts, unproject(prev[:2], torch.full((2, 1), 2.0), K))
    assert torch.equal(tgt, cur[:2])
    none = keypoint_icp_pairs(prev, torch.zeros(4), cur, torch.eye(4), K)
    assert none[0].shape == (0, 3) and none[1].shape == (0, 2)
