import math

import numpy as np
import torch

from neslam.geometry import Intrinsics, make_pose, so3_exp
from neslam.slam.keyframes import (
    Keyframe,
    frame_points,
    is_keyframe,
    overlap_ratios,
    select_window,
)

INTR = Intrinsics(40.0, 40.0, 19.5, 14.5, 40, 30)


def pose(yaw_deg=0.0, t=(0.0, 0.0, 0.0)):
    w = torch.tensor([[0.0, math.radians(yaw_deg), 0.0]])
    return make_pose(so3_exp(w), torch.tensor([t]))[0]


def kf(index, yaw=0.0, t=(0.0, 0.0, 0.0), depth=2.0):
    H, W = INTR.height, INTR.width
    d = torch.full((H, W), depth)
    return Keyframe(index, index / 30, torch.rand(H, W, 3), d, torch.full((H, W), 0.01),
                    pose(yaw, t), INTR)


def test_frame_points_lie_on_the_plane():
    k = kf(0, t=(0.5, 0.0, 0.0))
    p = frame_points(k, 100, torch.Generator().manual_seed(0))
    assert p.shape == (100, 3)
    torch.testing.assert_close(p[:, 2], torch.full((100,), 2.0))  # z = depth, camera at z=0
    empty = kf(1, depth=0.0)
    assert empty.n_valid == 0 and frame_points(empty, 10).shape == (0, 3)


def test_overlap_ratios_against_frustum_geometry():
    cur = kf(10)
    pts = frame_points(cur, 400, torch.Generator().manual_seed(0))
    same, behind, shifted = kf(0), kf(1, yaw=180.0), kf(2, t=(1.0, 0.0, 0.0))
    r = overlap_ratios(pts, [same, behind, shifted]).numpy()
    assert r[0] == 1.0 and r[1] == 0.0
    # the plane at z = 2 spans x in [-0.975, 1.025]; moving the camera 1 m right keeps points
    # with x > 1 - 0.975: an independent count of that half
    expect = float((pts[:, 0] >= 1.0 - 0.5 * 2.0 / 40 * 39).float().mean())
    assert abs(r[2] - expect) < 0.05


def test_select_window_contents_and_determinism():
    kfs = [kf(0), kf(5, yaw=180.0), kf(10), kf(15), kf(20), kf(25), kf(30, yaw=180.0)]
    cur = kf(35)
    w = select_window(kfs, cur, 5, torch.Generator().manual_seed(1))
    assert len(w) == 5
    assert w[-1] is cur and w[-2].index == 30  # current and the latest keyframe always
    chosen = [k.index for k in w[:-2]]
    assert 5 not in chosen  # looks away: no overlap, never chosen
    assert set(chosen) <= {0, 10, 15, 20, 25}
    w2 = select_window(kfs, cur, 5, torch.Generator().manual_seed(1))
    assert [k.index for k in w2] == [k.index for k in w]
    assert select_window([], cur, 5) == [cur]
    assert [k.index for k in select_window(kfs, cur, 2)] == [30, 35]


def test_is_keyframe():
    assert is_keyframe(0, None, 5, 100, 10)
    assert not is_keyframe(0, None, 5, 5, 10)  # no depth: not a keyframe
    assert not is_keyframe(3, 0, 5, 100, 10)
    assert is_keyframe(5, 0, 5, 100, 10)
    assert is_keyframe(7, 0, 5, 100, 10)  # frame 5 had no depth: the turn passed on
    assert np.isclose(kf(0).n_valid, INTR.width * INTR.height)


def test_global_keyframes_reach_views_that_do_not_overlap():
    kfs = [kf(0), kf(5, yaw=180.0), kf(10, yaw=180.0), kf(15), kf(20)]
    cur = kf(25)
    local = select_window(kfs, cur, 3, torch.Generator().manual_seed(0))
    assert all(k.index not in (5, 10) for k in local)
    seen_away = set()
    for seed in range(8):
        w = select_window(kfs, cur, 3, torch.Generator().manual_seed(seed), n_global=2)
        idx = [k.index for k in w]
        assert len(w) == 5 and len(set(idx)) == 5  # no keyframe twice
        assert w[-1] is cur and idx[-2] == 20 and idx == sorted(idx[:-1]) + [25]
        seen_away |= {i for i in idx if i in (5, 10)}
    assert seen_away == {5, 10}  # the views that look away get revisited too
    # more than there are: every keyframe once
    w = select_window(kfs, cur, 3, torch.Generator().manual_seed(0), n_global=10)
    assert sorted(k.index for k in w) == [0, 5, 10, 15, 20, 25]
