import numpy as np
import pytest
import torch

from neslam.errors import ShapeError
from neslam.geometry import Intrinsics, depth_agreement, depth_visibility, look_at, nearest_depth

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


def test_depth_agreement_against_a_wall_and_a_view_that_sees_past_it():
    # view 0: a wall at 2 m; view 1: the same camera moved 1 m back, so the wall reads 3 m
    # and the points' depths there are 1 m more; view 2 has no reading at all
    poses = torch.eye(4).repeat(3, 1, 1)
    poses[1, 2, 3] = -1.0
    depth = torch.stack([torch.full((30, 40), 2.0), torch.full((30, 40), 3.0),
                         torch.zeros(30, 40)])
    pts = torch.tensor([[0.0, 0.0, 1.5], [0.0, 0.0, 2.03], [0.0, 0.0, 2.4], [5.0, 0.0, 1.0]])
    c = depth_agreement(pts, poses, depth, CAM, tol=0.05)
    assert c.tolist() == [[2, 0, 0], [0, 2, 0], [0, 0, 2], [0, 0, 0]]
    # a surface where one view saw free space: the second view's wall moved 20 cm back
    depth[1] = 3.2
    c = depth_agreement(pts[1:2], poses, depth, CAM, tol=0.05)
    assert c.tolist() == [[1, 1, 0]]
    with pytest.raises(ShapeError):
        depth_agreement(pts, poses[:2], depth, CAM)


def test_depth_agreement_matches_a_brute_force_projection():
    g = torch.Generator().manual_seed(1)
    poses = torch.stack([torch.from_numpy(look_at([0.3 * k, 0.1, -1.0], [0.0, 0.0, 0.0],
                                                  up=(0.0, -1.0, 0.0))).float()
                         for k in range(3)])
    depth = 1.0 + torch.rand(3, 30, 40, generator=g) * 2
    depth[torch.rand(3, 30, 40, generator=g) < 0.2] = 0
    pts = torch.rand(200, 3, generator=g) * 2 - 1
    got = depth_agreement(pts, poses, depth, CAM, tol=0.1)
    K = CAM.matrix_tensor("cpu", torch.float32)
    want = torch.zeros_like(got)
    for f in range(3):
        Tcw = torch.linalg.inv(poses[f])
        for i, p in enumerate(pts):
            q = Tcw[:3, :3] @ p + Tcw[:3, 3]
            if q[2] <= 1e-3:
                continue
            u = (K[0, 0] * q[0] / q[2] + K[0, 2]).item()
            v = (K[1, 1] * q[1] / q[2] + K[1, 2]).item()
            if not (-0.5 <= u <= 39.5 and -0.5 <= v <= 29.5):
                continue
            d = depth[f, min(max(round(v), 0), 29), min(max(round(u), 0), 39)].item()
            if d <= 0:
                continue
            r = q[2].item() - d
            want[i, 0 if r < -0.1 else (1 if abs(r) <= 0.1 else 2)] += 1
    assert torch.equal(got, want)
    assert got.sum() > 50  # the views do see the points
