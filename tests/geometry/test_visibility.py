import numpy as np
import pytest
import torch

from neslam.errors import ShapeError
from neslam.geometry import Intrinsics, depth_visibility, look_at, nearest_depth

CAM = Intrinsics(40.0, 40.0, 19.5, 14.5, 40, 30)


def test_nearest_depth_matches_a_brute_force_minimum():
    g = torch.Generator().manual_seed(0)
    d = torch.rand(12, 17, generator=g) * 4
    d[torch.rand(12, 17, generator=g) < 0.3] = 0
    d[0, 0] = float("nan")
    got = nearest_depth(d, 3).numpy()
    dn = np.nan_to_num(d.numpy())
    for r in range(12):
        for c in range(17):
            win = dn[max(r - 1, 0):r + 2, max(c - 1, 0):c + 2]
            win = win[win > 0]
            assert got[r, c] == pytest.approx(win.min() if win.size else 0.0)
    with pytest.raises(ShapeError):
        nearest_depth(d, 2)


def test_depth_visibility_against_a_wall_at_two_metres():
    depth = torch.full((1, 30, 40), 2.0)
    poses = torch.eye(4)[None]
    # on the optical axis: in front (floater), on the wall, just behind, far behind; and one
    # point outside the view
    pts = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 2.0], [0.0, 0.0, 2.08], [0.0, 0.0, 2.5],
                        [0.0, 0.0, 1.96], [5.0, 0.0, 1.0]])
    seen, bad = depth_visibility(pts, poses, depth, CAM, behind_tol=0.1, front_tol=0.05)
    assert seen.tolist() == [True, True, True, False, True, False]
    assert bad.tolist() == [True, False, False, False, False, False]


def test_a_point_at_a_depth_edge_is_not_a_floater():
    # near half of the image at 1 m, far half at 3 m: a point on the near surface that rounds
    # onto the first far column must not count as seen through
    depth = torch.full((1, 30, 40), 3.0)
    depth[0, :, :20] = 1.0
    u_edge = 20.0  # first far column
    x = (u_edge - 0.4 - CAM.cx) / CAM.fx * 1.0
    p = torch.tensor([[x, 0.0, 1.0]])
    _, bad = depth_visibility(p, torch.eye(4)[None], depth, CAM)
    assert not bad.any()
    # one column further into the far side it is seen through
    x2 = (u_edge + 2.0 - CAM.cx) / CAM.fx * 1.0
    _, bad = depth_visibility(torch.tensor([[x2, 0.0, 1.0]]), torch.eye(4)[None], depth, CAM)
    assert bad.all()


def test_any_view_decides_and_shapes_are_checked():
    depth = torch.full((2, 30, 40), 2.0)
    away = torch.as_tensor(look_at(np.zeros(3), np.array([0.0, 0.0, -1.0]), up=(0, 1, 0)))
    poses = torch.stack([away.float(), torch.eye(4)])
    seen, bad = depth_visibility(torch.tensor([[0.0, 0.0, 1.0]]), poses, depth, CAM)
    assert seen.all() and bad.all()  # the second view sees it in front of its wall
    with pytest.raises(ShapeError):
        depth_visibility(torch.zeros(3), poses, depth, CAM)
    with pytest.raises(ShapeError):
        depth_visibility(torch.zeros(1, 3), poses, depth[:1], CAM)
    with pytest.raises(ShapeError):
        depth_visibility(torch.zeros(1, 3), poses, depth[:, :10], CAM)
