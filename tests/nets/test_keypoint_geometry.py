"""Homographies, homographic adaptation, matching and the ICP keypoint loss."""

import numpy as np
import pytest
import torch

from neslam.errors import ShapeError
from neslam.geometry import (
    make_pose,
    project,
    se3_exp,
    so3_exp,
    transform_points,
    unproject,
    warp_homography,
)
from neslam.nets.homographies import homographic_adaptation, sample_homography, warp_points
from neslam.nets.keypoint_matching import keypoint_icp_loss, mutual_nn_match
from neslam.nets.keypoint_net import KeypointNet, KeypointNetConfig

K = torch.tensor([[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]], dtype=torch.float64)


def test_sample_homography_maps_patch_onto_image_and_is_seeded():
    H, W = 120, 160
    for s in range(10):
        Hm = sample_homography(np.random.default_rng(s), H, W)
        corners = torch.tensor([[0.0, 0], [W - 1, 0], [W - 1, H - 1], [0, H - 1]],
                               dtype=torch.float64)
        src = warp_points(corners, torch.linalg.inv(Hm))
        # the source quad lies in the image, so the warp never shows empty border
        assert (src >= -0.5).all() and (src[:, 0] <= W - 0.5).all() and (src[:, 1] <= H - 0.5).all()
        torch.testing.assert_close(Hm, sample_homography(np.random.default_rng(s), H, W))
    assert not torch.allclose(sample_homography(np.random.default_rng(0), H, W),
                              sample_homography(np.random.default_rng(1), H, W))


def test_point_warp_matches_image_warp():
    H, W = 120, 160
    Hm = sample_homography(np.random.default_rng(3), H, W).float()
    img = torch.zeros(1, 1, H, W)
    pts = torch.tensor([[50.0, 40.0], [110.0, 60.0], [75.0, 85.0]])
    for u, v in pts.long().tolist():
        img[0, 0, v - 1:v + 2, u - 1:u + 2] = 1.0  # 3x3 blobs centred on the points
    warped, _ = warp_homography(img, Hm)
    got = warp_points(pts, Hm)
    for u, v in got.tolist():
        y0, x0 = int(round(v)), int(round(u))
        win = warped[0, 0, y0 - 4:y0 + 5, x0 - 4:x0 + 5]
        ys, xs = torch.meshgrid(torch.arange(y0 - 4, y0 + 5.0), torch.arange(x0 - 4, x0 + 5.0),
                                indexing="ij")
        # the blob's intensity centroid in the warped image sits where the point went
        cu, cv = (win * xs).sum() / win.sum(), (win * ys).sum() / win.sum()
        assert abs(cu - u) < 0.5 and abs(cv - v) < 0.5


def test_homographic_adaptation_identity_and_shape():
    torch.manual_seed(0)
    net = KeypointNet(KeypointNetConfig((4, 8, 8, 16), 16, 8)).eval()
    img = torch.rand(1, 1, 48, 64)
    ha0 = homographic_adaptation(net, img, n_homographies=0)
    torch.testing.assert_close(ha0, net(img)["heatmap"].detach())
    ha = homographic_adaptation(net, img, n_homographies=4, rng=np.random.default_rng(0))
    assert ha.shape == (1, 1, 48, 64) and torch.isfinite(ha).all()
    ha2 = homographic_adaptation(net, img, n_homographies=4, rng=np.random.default_rng(0))
    torch.testing.assert_close(ha, ha2, atol=0, rtol=0)


def test_mutual_nn_match():
    g = torch.Generator().manual_seed(0)
    a = torch.nn.functional.normalize(torch.randn(10, 16, generator=g), dim=1)
    perm = torch.randperm(10, generator=g)
    b = a[perm] + 0.01 * torch.randn(10, 16, generator=g)
    b = torch.nn.functional.normalize(b, dim=1)
    m = mutual_nn_match(a, b)
    assert len(m) == 10
    assert (perm[m[:, 1]] == m[:, 0]).all()
    assert mutual_nn_match(a, torch.zeros(0, 16)).shape == (0, 2)
    with pytest.raises(ShapeError):
        mutual_nn_match(a, torch.zeros(3, 8))


def _scene(n=40, seed=0):
    g = torch.Generator().manual_seed(seed)
    uv = torch.rand(n, 2, generator=g, dtype=torch.float64) * torch.tensor([150.0, 110]) + 5
    d = 1.0 + 2 * torch.rand(n, generator=g, dtype=torch.float64)
    w = torch.tensor([[0.02, -0.03, 0.01]], dtype=torch.float64)
    T = make_pose(so3_exp(w)[0], torch.tensor([0.05, -0.02, 0.03], dtype=torch.float64))
    cur = project(transform_points(T, unproject(uv, d[:, None], K)), K)
    return uv, d, cur, T


def test_icp_loss_zero_at_true_pose_positive_elsewhere():
    uv, d, cur, T = _scene()
    idx = torch.stack([torch.arange(40), torch.arange(40)], 1)
    assert keypoint_icp_loss(uv, d, cur, T, K, idx).item() < 1e-9
    # nearest-neighbour correspondences find the same pairs at the true pose
    assert keypoint_icp_loss(uv, d, cur, T, K).item() < 1e-9
    T_off = T @ se3_exp(torch.tensor([[0.01, 0, 0, 0, 0.01, 0]], dtype=torch.float64))[0]
    assert keypoint_icp_loss(uv, d, cur, T_off, K, idx).item() > 0.5


def test_icp_loss_gradient_matches_finite_differences():
    uv, d, cur, T = _scene(seed=1)
    idx = torch.stack([torch.arange(40), torch.arange(40)], 1)
    T0 = T @ se3_exp(torch.tensor([[0.02, -0.01, 0.03, 0.01, 0.02, -0.01]],
                                  dtype=torch.float64))[0]

    def f(xi):
        return keypoint_icp_loss(uv, d, cur, T0 @ se3_exp(xi[None])[0], K, idx)

    xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    f(xi).backward()
    eps = 1e-6
    fd = torch.stack([(f(eps * e) - f(-eps * e)) / (2 * eps) for e in torch.eye(6,
                      dtype=torch.float64)])
    torch.testing.assert_close(xi.grad, fd.detach(), rtol=1e-4, atol=1e-6)
    assert xi.grad.norm() > 1.0


def test_icp_loss_depth_image_outliers_and_errors():
    uv, d, cur, T = _scene(seed=2)
    depth = torch.zeros(120, 160, dtype=torch.float64)
    uvr = uv.round()
    depth[uvr[:, 1].long(), uvr[:, 0].long()] = d
    idx = torch.stack([torch.arange(40), torch.arange(40)], 1)
    cur_r = project(transform_points(T, unproject(uvr, d[:, None], K)), K)
    assert keypoint_icp_loss(uvr, depth, cur_r, T, K, idx).item() < 1e-9
    # one grossly wrong match is ignored with max_px
    bad = idx.clone()
    bad[0, 1] = 5
    assert keypoint_icp_loss(uvr, depth, cur_r, T, K, bad).item() > 0.1
    assert keypoint_icp_loss(uvr, depth, cur_r, T, K, bad, max_px=3.0).item() < 1e-9
    # no depth anywhere: zero loss that still has a graph
    Tg = T.clone().requires_grad_(True)
    z = keypoint_icp_loss(uvr, torch.zeros_like(depth), cur_r, Tg, K, idx)
    assert z.item() == 0.0 and z.requires_grad
    with pytest.raises(ShapeError):
        keypoint_icp_loss(uv[:, :1], d, cur, T, K)
    with pytest.raises(ShapeError):
        keypoint_icp_loss(uv, d[:5], cur, T, K)


class _PixelDetector(torch.nn.Module):
    """A 'detector' whose heatmap is its input: homographic adaptation must give the
    image back, which it does only when each heatmap is unwarped with H^-1, not H."""

    def forward(self, x):
        return {"heatmap": x}


def test_homographic_adaptation_unwarps_each_heatmap_with_the_inverse():
    g = torch.Generator().manual_seed(0)
    coarse = torch.rand(1, 1, 6, 8, generator=g)
    img = torch.nn.functional.interpolate(coarse, size=(48, 64), mode="bicubic",
                                          align_corners=False).clamp(0, 1)
    ha = homographic_adaptation(_PixelDetector(), img, n_homographies=6,
                                rng=np.random.default_rng(1))
    err = (ha - img).abs().mean().item()
    spread = (img - img.mean()).abs().mean().item()
    # interpolation blur only; a heatmap unwarped with H lands a whole warp away
    assert err < 0.1 * spread, (err, spread)
    # and the warps really move the image: one of them alone, not unwarped, is far off
    from neslam.nets.homographies import warp_homography

    H = sample_homography(np.random.default_rng(1), 48, 64).to(img.dtype)
    moved, _ = warp_homography(img, H[None])
    assert (moved - img).abs().mean().item() > 0.3 * spread
