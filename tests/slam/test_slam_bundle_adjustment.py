"""neslam.slam.bundle_adjustment: keyframe poses refined in the colour stage of mapping."""

import copy

import pytest
import torch

from neslam.slam.mapper import Mapper, sample_window_rays
from neslam.slam.motion import perturb_pose

from .conftest import pose_error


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
    mapper = Mapper.from_config(copy.deepcopy(fitted["field"]), cfg, 0)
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
    mapper = Mapper.from_config(copy.deepcopy(fitted["field"]), cfg, 0)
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
