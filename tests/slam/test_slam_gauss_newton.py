"""Gauss-Newton keypoint tracking (tracking.keypoint_solver: gauss_newton) on an analytic scene."""

import math
from types import SimpleNamespace

import pytest
import torch
from torch import nn

from neslam.errors import ConfigError
from neslam.geometry import Intrinsics, pixel_grid, pixel_rays, pose_inverse, se3_log
from neslam.slam.config import load_config
from neslam.slam.gauss_newton import NormalEquations, render_with_jacobians
from neslam.slam.motion import perturb_pose
from neslam.slam.tracker import Tracker, TrackTarget

INTR = Intrinsics(60.0, 60.0, 31.5, 23.5, 64, 48)


class BoxRoomField(nn.Module):
    """Stub: the inside of the box [-1, 1] x [-1, 1] x [-1, 3] (SDF positive in free space)
    with a smooth colour texture, so depth and colour pin all six pose coordinates. A small
    beta keeps the rendered depth within about a millimetre of the exact one (0.01 moves the
    loss minimum about 5 mm from the true pose)."""

    def __init__(self, beta=0.003):
        super().__init__()
        self.cfg = SimpleNamespace(sdf=True, beta_min=1e-4)
        self.beta = nn.Parameter(torch.tensor(beta - 1e-4))
        self.register_buffer("_bounds", torch.tensor([[-2.0, -2, -2], [2, 2, 4]]))

    @property
    def bounds(self):
        return self._bounds

    @staticmethod
    def texture(x):
        return torch.sigmoid(torch.stack([
            3 * torch.sin(6 * x[:, 0]) + 3 * torch.sin(5 * x[:, 1]),
            3 * torch.sin(7 * x[:, 1] + 4 * x[:, 2]),
            3 * torch.sin(5 * x[:, 2] - 6 * x[:, 0])], -1))

    def query(self, x, stage="fine", coarse=True):
        walls = torch.stack([x[:, 0] + 1, 1 - x[:, 0], x[:, 1] + 1, 1 - x[:, 1],
                             x[:, 2] + 1, 3 - x[:, 2]], -1)
        s = walls.min(-1).values
        out = {"sdf": s, "sdf_mid": s, "sdf_coarse": s}
        if stage == "color":
            out["color"] = self.texture(x)
        return out


def pose_error(a, b):
    xi = se3_log((pose_inverse(a) @ b)[None].double())[0]
    return float(xi[:3].norm()), math.degrees(float(xi[3:].norm()))


@pytest.fixture(scope="module")
def box_frame():
    field = BoxRoomField()
    gt = perturb_pose(torch.eye(4), [0.1, -0.05, 0.2, 0.1, 0.15, -0.05])
    K = INTR.matrix_tensor()
    # the exact frame: ray-box intersection (the rays start inside), its texture there
    uv = pixel_grid(INTR.height, INTR.width).reshape(-1, 2)
    o, d = pixel_rays(uv[None], K, gt[None])
    o, d = o[0], d[0]
    lo, hi = torch.tensor([-1.0, -1, -1]), torch.tensor([1.0, 1, 3])
    t_exit = torch.where(d > 0, (hi - o) / d, (lo - o) / d).min(-1).values
    depth = t_exit.reshape(INTR.height, INTR.width)  # directions have camera z = 1
    color = field.texture(o + t_exit[:, None] * d).reshape(INTR.height, INTR.width, 3)
    target = TrackTarget(color, depth, torch.full_like(depth, 0.01), K)
    return field, gt, target


def test_render_jacobians_match_autograd_through_the_pose(box_frame):
    from neslam.geometry import se3_exp
    from neslam.render import render_rays, sample_along_rays

    field, gt, target = box_frame
    gen = torch.Generator().manual_seed(0)
    uv = torch.rand(10, 2, generator=gen) * torch.tensor([63.0, 47.0])
    D = target.depth[uv[:, 1].round().long(), uv[:, 0].round().long()]
    t = sample_along_rays(torch.full_like(D, 0.1), torch.full_like(D, 6.0), 8, 16,
                          prior_depth=D, prior_std=torch.full_like(D, 0.03), generator=gen)

    def channels(xi):
        o, d = pixel_rays(uv[None], target.K, (gt @ se3_exp(xi[None])[0])[None])
        r = render_rays(field, o[0], d[0], t, "color")
        return torch.cat([r["depth"][:, None], r["depth_coarse"][:, None], r["color"]], -1)

    J = torch.autograd.functional.jacobian(channels, torch.zeros(6))
    out, jac = render_with_jacobians(field, uv, target.K, gt, t)
    mine = torch.cat([jac["depth"], jac["depth_coarse"], jac["color"]], 1)
    assert torch.allclose(J, mine, atol=1e-5 * float(J.abs().max()))
    assert torch.allclose(out["depth"], channels(torch.zeros(6))[:, 0])
    assert field.beta.grad is None  # the map is only read
    # a colour-free loss skips the colour Jacobians, not the depth ones nor the render
    out2, jac2 = render_with_jacobians(field, uv, target.K, gt, t, color=False)
    assert set(jac2) == {"depth", "depth_coarse"}
    for k in jac2:  # the batched matmul's shape differs, so rounding may too
        torch.testing.assert_close(jac2[k], jac[k], rtol=1e-6, atol=1e-7 * float(J.abs().max()))
    torch.testing.assert_close(out2["color"], out["color"], rtol=0, atol=0)


def test_gauss_newton_at_colour_weight_zero_ignores_the_colours(box_frame, monkeypatch):
    from neslam.slam import gauss_newton as gn

    field, gt, target = box_frame
    asked = []
    real = gn.render_with_jacobians

    def spy(*a, color=True):
        asked.append(color)
        return real(*a, color=color)

    monkeypatch.setattr(gn, "render_with_jacobians", spy)
    start = perturb_pose(gt, [0.01, -0.01, 0.005, 0.005, -0.01, 0.005])
    kp = pixel_select(1)(40)
    noise = torch.rand(target.color.shape, generator=torch.Generator().manual_seed(2))
    poses = {}
    for w in (0.0, 0.15):
        for name, color in (("image", target.color), ("noise", noise)):
            tgt = TrackTarget(color, target.depth, target.std, target.K, keypoints=kp)
            cfg = gn_config(f"tracking.color_weight={w}", "tracking.gn_iters=3")
            asked.clear()
            res = Tracker.from_config(cfg, lr=1e-3, seed=0).track(field, tgt, start, pixel_select())
            assert res.ok, res.reason
            poses[w, name] = res.pose
            # the colour Jacobians (three of five backward passes) only where they are used
            assert asked == [w > 0] * 3
    assert torch.equal(poses[0.0, "image"], poses[0.0, "noise"])
    assert not torch.equal(poses[0.15, "image"], poses[0.15, "noise"])


def gn_config(*extra):
    return load_config(None, ["tracking.keypoint_solver=gauss_newton", "tracking.gn_iters=10",
                              "tracking.gn_damping=0", "tracking.n_pixels=256",
                              "tracking.icp_weight=0", *extra])


def pixel_select(seed=0):
    gen = torch.Generator().manual_seed(seed)
    return lambda n: (torch.rand(n, 2, generator=gen) * torch.tensor([55.0, 39.0]) + 4).round()


def test_gauss_newton_recovers_a_perturbed_pose(box_frame):
    field, gt, target = box_frame
    start = perturb_pose(gt, [0.02, -0.015, 0.01, 0.01, -0.015, 0.01])
    # fixed 3x3 patches on 40 keypoints, as keypoint tracking uses them
    target = TrackTarget(target.color, target.depth, target.std, target.K,
                         keypoints=pixel_select(1)(40))
    res = Tracker.from_config(gn_config(), lr=1e-3, seed=0).track(field, target, start,
                                                                 pixel_select())
    assert res.ok, res.reason
    t0, r0 = pose_error(gt, start)
    t1, r1 = pose_error(gt, res.pose)
    # measured: 2.7 cm / 1.18 deg -> 0.35 cm / 0.05 deg (8 Adam steps: 2.6 cm / 0.6 deg)
    assert t1 < 0.3 * t0 and r1 < 0.2 * r0, (t0, r0, t1, r1)
    assert res.loss_final < res.loss_init and res.iters == 10


def test_random_pixel_frames_keep_adam(box_frame):
    """The solver setting is for keypoint frames: random pixels (and their fallbacks) are
    redrawn every step, which suits Adam and not Gauss-Newton."""
    field, gt, target = box_frame
    start = perturb_pose(gt, [0.02, -0.015, 0.01, 0.01, -0.015, 0.01])
    runs = [Tracker.from_config(load_config(None, sets), lr=1e-3, seed=0).track(
                field, target, start, pixel_select())
            for sets in ([], ["tracking.keypoint_solver=gauss_newton"])]
    assert torch.equal(runs[0].pose, runs[1].pose) and runs[1].iters == 8


def test_normal_equations_solve_a_robust_linear_fit():
    """IRLS steps on sum |A x - b| with 10 % gross outliers reach the inlier solution."""
    gen = torch.Generator().manual_seed(0)
    A = torch.randn(200, 6, generator=gen, dtype=torch.float64)
    x_true = torch.tensor([0.1, -0.2, 0.05, 0.3, -0.1, 0.2], dtype=torch.float64)
    b = A @ x_true
    b[::10] += 5 * torch.randn(20, generator=gen, dtype=torch.float64)
    x = torch.zeros(6, dtype=torch.float64)
    for _ in range(30):
        neq = NormalEquations()
        neq.add_l1(A @ x - b, A, 1.0 / 200, 1e-9)
        x = x + neq.step(0.0, 10.0, 10.0)
    assert torch.allclose(x, x_true, atol=1e-5)
    ls = torch.linalg.lstsq(A, b[:, None]).solution[:, 0]
    assert (ls - x_true).abs().max() > 1e-2  # least squares would not get there


def test_steps_are_clipped_and_empty_equations_do_not_move():
    neq = NormalEquations()
    assert torch.equal(neq.step(0.1, 0.01, 0.01), torch.zeros(6, dtype=torch.float64))
    J = torch.eye(6, dtype=torch.float64)
    neq.add_l1(torch.full((6,), 1.0, dtype=torch.float64), J, 1.0, 1e-3)
    xi = neq.step(0.0, 0.02, 0.01)
    assert float(xi[:3].norm()) == pytest.approx(0.02)
    assert float(xi[3:].norm()) == pytest.approx(0.01)


@pytest.mark.parametrize("bad", ["tracking.keypoint_solver=lbfgs", "tracking.gn_iters=-1",
                                 "tracking.gn_damping=-0.1", "tracking.gn_max_step_m=0",
                                 "tracking.gn_max_step_deg=nan"])
def test_bad_solver_settings_are_refused(bad):
    with pytest.raises(ConfigError, match=bad.split("=")[0]):
        load_config(None, [bad])


def test_gauss_newton_icp_term_alone_recovers_the_motion():
    """Steps on L_ICP only (keypoints of a previous frame seen again after a known motion)
    reach that motion: the ICP Jacobians and the pair search agree."""
    from neslam.geometry import project, transform_points, unproject
    from neslam.slam import gauss_newton as gn
    from neslam.slam.pose_losses import KeypointTerm

    gen = torch.Generator().manual_seed(3)
    K = INTR.matrix_tensor()
    T_prev = torch.eye(4)
    T_cur = perturb_pose(T_prev, [0.03, -0.01, 0.02, 0.02, 0.01, -0.015])
    uv = torch.rand(60, 2, generator=gen) * torch.tensor([60.0, 44.0]) + 2
    depth = 1.5 + torch.rand(60, generator=gen)
    pts = transform_points(pose_inverse(T_cur) @ T_prev, unproject(uv, depth[:, None], K))
    desc = torch.eye(60)  # each keypoint matches only itself
    term = KeypointTerm(uv, depth, desc, T_prev, project(pts, K), desc)
    target = TrackTarget(torch.zeros(48, 64, 3), torch.zeros(48, 64), torch.zeros(48, 64), K,
                         icp=term)
    tracker = Tracker.from_config(
        load_config(None, ["tracking.icp_radius=40", "tracking.icp_max_px=60"]), lr=1e-3)
    T = perturb_pose(T_cur, [0.01, 0.01, -0.01, -0.01, 0.01, 0.005])
    for _ in range(8):
        neq = gn.NormalEquations()
        gn.icp_equations(neq, [term], T, K, 1.0, lambda k, T_cp: tracker.icp_pairs(target, k, T_cp))
        T = gn.apply_step(T, neq.step(0.0, 0.05, 0.05))
    t, r = pose_error(T_cur, T)
    assert t < 1e-3 and r < 0.05, (t, r)
