"""neslam.slam.tracker: pose optimisation against the fitted tiny-room map, the motion model,
fallbacks on bad losses and jumps."""

import copy

import pytest
import torch

from neslam.slam.motion import constant_velocity, perturb_pose
from neslam.slam.tracker import Tracker, TrackTarget

from .conftest import pose_error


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
    # only loosely (measured ratios after 30 steps, with the detail hash: translation
    # 0.78-0.81, rotation 0.25-0.32 over three seeds; without it 0.43-0.71 / 0.45-0.61), so a
    # single draw sits too close to any fixed bound.
    for seed in range(3):
        tracker = Tracker.from_config(cfg, lr=1e-3, seed=seed)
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
    assert t_med < 0.9 and r_med < 0.5, ratios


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
        return Tracker.from_config(cfg, lr=1e-3, seed=0).track(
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
        res = Tracker.from_config(cfg, lr=1e-3, seed=0).track(
            fitted["field"], target, start,
            lambda n, gen=gen: valid[torch.randint(len(valid), (n,), generator=gen)])
        assert res.ok, res.reason
        poses.append(res.pose)
    assert torch.equal(poses[0], poses[1]) == (color_weight == 0)
    # without the colour term the render decodes no colour (the cheaper "fine" query)
    uv = valid[:64]
    out, _ = Tracker.from_config(cfg, lr=1e-3, seed=0)._render(fitted["field"], target, uv,
                                                               start)
    assert ("color" in out) == (color_weight > 0)


def test_nan_loss_falls_back_to_motion_model(fitted, monkeypatch):
    cfg, kf = fitted["cfg"], fitted["kf"]
    tracker = Tracker.from_config(cfg, lr=3e-3, seed=0)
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
    tracker = Tracker.from_config(cfg, lr=5e-2, seed=0)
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


def _toy_track(loss_fn, iters, average, lr, seed=0):
    """Tracker.track on a loss of the pose alone (no map): ``loss_fn(T (4, 4), it)``."""
    from neslam.slam.config import SLAMConfig

    cfg = SLAMConfig()
    cfg.tracking.iters, cfg.tracking.average_iters = iters, average
    cfg.validate()
    tracker = Tracker.from_config(cfg, lr=lr, seed=seed)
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


def test_constant_velocity_scales_the_motion_across_dropped_frames():
    from neslam.slam.motion import interval_ratio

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
