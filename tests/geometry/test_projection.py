import torch

from neslam.geometry import (
    Intrinsics,
    backproject_depth,
    depth_to_world_points,
    in_frustum,
    pixel_grid,
    pixel_rays,
    project,
    se3_exp,
    transform_points,
    world_to_pixels,
)

INTR = Intrinsics(120.0, 115.0, 39.5, 30.2, 80, 60)


def test_project_backproject_returns_pixel_grid():
    K = INTR.matrix_tensor(dtype=torch.float64)[None]
    depth = torch.rand(2, 1, 60, 80, dtype=torch.float64) * 3 + 0.5
    pts = backproject_depth(depth, K)
    assert pts.shape == (2, 3, 60, 80)
    assert torch.allclose(pts[:, 2:3], depth)
    uv = project(pts.permute(0, 2, 3, 1), K[:, None, None])
    grid = pixel_grid(60, 80, dtype=torch.float64).expand(2, 60, 80, 2)
    assert torch.allclose(uv, grid, atol=1e-9)


def test_world_to_pixels_round_trip_through_pose():
    K = INTR.matrix_tensor(dtype=torch.float64)
    T = se3_exp(torch.tensor([[0.3, -0.2, 0.5, 0.1, 0.4, -0.2]], dtype=torch.float64))
    depth = torch.full((1, 1, 60, 80), 2.0, dtype=torch.float64)
    pw = depth_to_world_points(depth, K, T)
    uv, z = world_to_pixels(pw, K, T)
    assert torch.allclose(uv[0], pixel_grid(60, 80, dtype=torch.float64).reshape(-1, 2), atol=1e-8)
    assert torch.allclose(z, torch.full_like(z, 2.0))


def test_pixel_rays_reach_backprojected_points():
    K = INTR.matrix_tensor(dtype=torch.float64)
    T = se3_exp(torch.tensor([[0.1, 0.2, -0.3, -0.2, 0.1, 0.3]], dtype=torch.float64))
    uv = torch.tensor([[[3.0, 4.0], [70.5, 50.25]]], dtype=torch.float64)
    d = torch.tensor([[1.5, 4.0]], dtype=torch.float64)
    o, r = pixel_rays(uv, K, T)
    p_ray = o + r * d[..., None]
    uv2, z = world_to_pixels(p_ray, K, T)
    assert torch.allclose(uv2, uv, atol=1e-9) and torch.allclose(z, d, atol=1e-9)


def test_in_frustum():
    uv = torch.tensor([[0.0, 0.0], [79.4, 59.4], [-1.0, 5.0], [10.0, 70.0], [5.0, 5.0]])
    z = torch.tensor([1.0, 1.0, 1.0, 1.0, -1.0])
    assert in_frustum(uv, z, 80, 60).tolist() == [True, True, False, False, False]
    assert in_frustum(uv, z, 80, 60, border=1.0).tolist() == [False, False, False, False, False]


def test_gradcheck_projection_wrt_pose():
    K = INTR.matrix_tensor(dtype=torch.float64)
    pts = torch.tensor([[[0.2, -0.1, 2.0], [-0.5, 0.3, 3.0], [0.1, 0.1, 1.5]]], dtype=torch.float64)

    def f(xi):
        T = se3_exp(xi)
        pc = transform_points(T, pts)
        return project(pc, K)

    xi0 = torch.tensor([[0.01, -0.02, 0.03, 0.02, 0.01, -0.01]], dtype=torch.float64,
                       requires_grad=True)
    assert torch.autograd.gradcheck(f, (xi0,), eps=1e-6, atol=1e-5)
    # at exactly zero (where PoseParameter starts) gradients exist and are finite
    xi = torch.zeros(1, 6, dtype=torch.float64, requires_grad=True)
    f(xi).sum().backward()
    assert torch.isfinite(xi.grad).all() and xi.grad.abs().sum() > 0
