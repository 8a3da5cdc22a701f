import math

import torch

from neslam.geometry import (
    Intrinsics,
    depth_consistency,
    pose_inverse,
    se3_exp,
    warp_frame_depth,
    warp_homography,
)

H, W = 48, 64
INTR = Intrinsics(60.0, 60.0, 31.5, 23.5, W, H)


def plane_depth(T_wc: torch.Tensor, z_plane: float = 3.0) -> torch.Tensor:
    """Analytic depth of the world plane z = z_plane seen by camera T_wc (B=1)."""
    from neslam.geometry import pixel_grid, pixel_rays

    uv = pixel_grid(H, W, dtype=torch.float64).reshape(1, -1, 2)
    o, d = pixel_rays(uv, INTR.matrix_tensor(dtype=torch.float64), T_wc)
    t = (z_plane - o[..., 2]) / d[..., 2]
    return t.reshape(1, 1, H, W)


def texture_on_plane(T_wc: torch.Tensor, z_plane: float = 3.0) -> torch.Tensor:
    """Smooth analytic texture painted on the plane, seen by camera T_wc: (1, 3, H, W)."""
    from neslam.geometry import pixel_grid, pixel_rays

    uv = pixel_grid(H, W, dtype=torch.float64).reshape(1, -1, 2)
    o, d = pixel_rays(uv, INTR.matrix_tensor(dtype=torch.float64), T_wc)
    t = (z_plane - o[..., 2]) / d[..., 2]
    p = o + d * t[..., None]
    x, y = p[..., 0], p[..., 1]
    chans = [torch.sin(3 * x) * torch.cos(2 * y), torch.cos(4 * x + y), torch.sin(x - 3 * y)]
    return (0.5 + 0.5 * torch.stack(chans, 1)).reshape(1, 3, H, W)


def test_identity_warp_returns_image():
    img = torch.rand(2, 3, H, W, dtype=torch.float64)
    depth = torch.rand(2, 1, H, W, dtype=torch.float64) + 1.0
    depth[0, 0, :5, :5] = 0
    I = torch.eye(4, dtype=torch.float64).expand(2, 4, 4)
    warped, valid = warp_frame_depth(img, depth, I, INTR.matrix_tensor(dtype=torch.float64))
    assert torch.allclose(warped * valid, img * valid, atol=1e-9)
    assert valid[0, 0, :5, :5].sum() == 0 and valid[1].all()


def test_depth_warp_between_rendered_views_matches_second_view():
    K = INTR.matrix_tensor(dtype=torch.float64)
    T_a = se3_exp(torch.tensor([[0.0, 0.0, 0.0, 0.0, 0.0, 0.0]], dtype=torch.float64))
    T_b = se3_exp(torch.tensor([[0.15, -0.05, 0.1, 0.03, -0.05, 0.02]], dtype=torch.float64))
    img_a = texture_on_plane(T_a)
    img_b = texture_on_plane(T_b)
    depth_b = plane_depth(T_b)
    # render a into b's view: source a, destination b
    T_a_b = pose_inverse(T_a) @ T_b
    warped, valid = warp_frame_depth(img_a, depth_b, T_a_b, K)
    m = valid.bool().expand_as(warped)
    assert m.float().mean() > 0.6
    err = (warped - img_b)[m].abs()
    # only bilinear interpolation error of a smooth texture remains
    assert err.mean() < 5e-3, err.mean()
    # a wrong pose is visibly worse: the test can fail
    T_wrong = T_a_b @ se3_exp(torch.tensor([[0.05, 0, 0, 0, 0, 0]], dtype=torch.float64))
    warped2, valid2 = warp_frame_depth(img_a, depth_b, T_wrong, K)
    m2 = (valid2.bool() & valid.bool()).expand_as(warped)
    assert (warped2 - img_b)[m2].abs().mean() > 5 * err.mean()


def test_homography_warp_of_pure_rotation_matches_depth_warp():
    K = INTR.matrix_tensor(dtype=torch.float64)
    R_xi = torch.tensor([[0.0, 0.0, 0.0, 0.02, -0.03, 0.01]], dtype=torch.float64)
    T_src_dst = se3_exp(R_xi)
    img = texture_on_plane(torch.eye(4, dtype=torch.float64)[None])
    depth = torch.full((1, 1, H, W), 2.0, dtype=torch.float64)
    by_depth, valid = warp_frame_depth(img, depth, T_src_dst, K)
    # pure rotation: dst pixel x_d maps to src K R K^-1 x_d; warp_perspective wants src->dst
    Hm = K @ T_src_dst[0, :3, :3] @ torch.linalg.inv(K)
    by_h, mask = warp_homography(img, torch.linalg.inv(Hm)[None])
    m = (valid.bool() & mask.bool()).expand_as(img)
    assert m.float().mean() > 0.7
    assert (by_h - by_depth)[m].abs().max() < 1e-6


def test_depth_consistency_flags_inconsistent_pixels():
    K = INTR.matrix_tensor(dtype=torch.float64)
    T_a = torch.eye(4, dtype=torch.float64)[None]
    T_b = se3_exp(torch.tensor([[0.1, 0.0, 0.05, 0.0, 0.04, 0.0]], dtype=torch.float64))
    d_a, d_b = plane_depth(T_a), plane_depth(T_b)
    T_b_a = pose_inverse(T_b) @ T_a
    ok = depth_consistency(d_a, d_b, T_b_a, K)
    assert ok.float().mean() > 0.6
    bad = d_a.clone()
    bad[..., 10:20, 10:20] += 0.5
    ok2 = depth_consistency(bad, d_b, T_b_a, K)
    assert not ok2[..., 10:20, 10:20].any()
    assert ok2[..., 30:40, 30:40].all() == ok[..., 30:40, 30:40].all()
    assert math.isclose(float(ok2[..., 30:, 30:].float().mean()),
                        float(ok[..., 30:, 30:].float().mean()))


def test_splat_depth_identity_gives_the_depth_back():
    from neslam.geometry import splat_depth

    d = plane_depth(torch.eye(4, dtype=torch.float64)[None])
    d[..., 5:9, 10:20] = 0  # a hole stays a hole
    out = splat_depth(d, torch.eye(4, dtype=torch.float64), INTR.matrix_tensor(dtype=torch.float64))
    assert torch.allclose(out, d, atol=1e-9)


def test_splat_depth_matches_the_analytic_plane_in_the_moved_view():
    from neslam.geometry import splat_depth

    K = INTR.matrix_tensor(dtype=torch.float64)
    T_a = torch.eye(4, dtype=torch.float64)[None]
    T_b = T_a @ se3_exp(torch.tensor([[0.05, -0.03, 0.02, 0.02, -0.03, 0.01]],
                                     dtype=torch.float64))
    out = splat_depth(plane_depth(T_a), (pose_inverse(T_b) @ T_a)[0], K)
    truth = plane_depth(T_b)
    hit = out > 0
    inner = torch.zeros_like(hit)
    inner[..., 4:-4, 4:-4] = True
    assert hit[inner].float().mean() > 0.9  # the view moved a few pixels: its border is new
    # nearest-pixel splatting: a point lands within half a pixel of its true pixel
    assert ((out - truth).abs()[hit] / truth[hit]).max() < 0.01


def test_splat_depth_keeps_the_nearest_point_like_a_brute_force_z_buffer():
    from neslam.geometry import project, splat_depth, transform_points, unproject

    g = torch.Generator().manual_seed(3)
    h, w = 9, 12
    K = torch.tensor([[10.0, 0, 5.5], [0, 10.0, 4.0], [0, 0, 1]], dtype=torch.float64)
    d = 1 + 2 * torch.rand(2, 1, h, w, generator=g, dtype=torch.float64)
    d[0, 0, 2, 3] = 0
    T = se3_exp(torch.tensor([[0.3, 0.1, -0.1, 0.1, 0.2, -0.1],
                              [-0.2, 0.0, 0.3, -0.2, 0.1, 0.3]], dtype=torch.float64))
    out = splat_depth(d, T, K, size=(7, 10))
    ref = torch.zeros(2, 1, 7, 10, dtype=torch.float64)
    for b in range(2):
        for v in range(h):
            for u in range(w):
                if d[b, 0, v, u] <= 0:
                    continue
                p = unproject(torch.tensor([[u, v]], dtype=torch.float64),
                              d[b, 0, v, u].reshape(1, 1), K)
                q = transform_points(T[b], p)
                if q[0, 2] <= 1e-6:
                    continue
                uu, vv = project(q, K)[0].round().long().tolist()
                if 0 <= uu < 10 and 0 <= vv < 7:
                    z = ref[b, 0, vv, uu]
                    ref[b, 0, vv, uu] = q[0, 2] if z == 0 else min(z, q[0, 2])
    assert (out > 0).sum() > 20 and torch.allclose(out, ref, atol=1e-9)


def test_splat_depth_refuses_a_depth_without_channel_axis():
    import pytest

    from neslam.errors import ShapeError
    from neslam.geometry import splat_depth

    with pytest.raises(ShapeError, match="depth_src"):
        splat_depth(torch.ones(5, 6), torch.eye(4), INTR.matrix_tensor())


def test_splat_depth_index_names_the_source_pixel_that_won():
    from neslam.geometry import splat_depth

    g = torch.Generator().manual_seed(4)
    d = 1 + torch.rand(1, 1, 6, 8, generator=g)
    T = se3_exp(torch.tensor([[0.05, 0.0, 0.1, 0.0, 0.05, 0.0]]))[0]
    K = torch.tensor([[8.0, 0, 3.5], [0, 8.0, 2.5], [0, 0, 1]])
    depth, idx = splat_depth(d, T, K, return_index=True)
    hit = idx >= 0
    assert torch.equal(hit, depth > 0) and hit.sum() > 10
    # the winner's own depth, moved into the view, is the splatted depth
    from neslam.geometry import backproject_depth, transform_points

    pts = transform_points(T, backproject_depth(d, K).flatten(2).transpose(1, 2)[0])
    assert torch.allclose(pts[idx[hit], 2], depth[hit])
