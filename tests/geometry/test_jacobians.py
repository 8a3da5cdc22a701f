"""Analytic pose Jacobians against autograd through se3_exp."""

import pytest
import torch

from neslam.errors import ShapeError
from neslam.geometry import Intrinsics, pixel_rays, pose_inverse, project, se3_exp, transform_points
from neslam.geometry.jacobians import projection_pose_jacobian, ray_pose_jacobian, skew

INTR = Intrinsics(120.0, 115.0, 39.5, 30.2, 80, 60)
K = INTR.matrix_tensor(dtype=torch.float64)
T_WC = se3_exp(torch.tensor([[0.3, -0.2, 0.5, 0.4, -0.7, 0.2]], dtype=torch.float64))[0]


def test_skew_is_the_cross_product():
    a, b = torch.randn(5, 3, dtype=torch.float64), torch.randn(5, 3, dtype=torch.float64)
    assert torch.allclose(skew(a) @ b[..., None], torch.cross(a, b, dim=-1)[..., None])
    with pytest.raises(ShapeError):
        skew(torch.zeros(4))


def test_ray_pose_jacobian_matches_autograd():
    uv = torch.rand(9, 2, dtype=torch.float64) * torch.tensor([80.0, 60.0], dtype=torch.float64)

    def rays(xi):
        o, d = pixel_rays(uv[None], K, (T_WC @ se3_exp(xi[None])[0])[None])
        return torch.cat([o[0], d[0]], -1)

    J = torch.autograd.functional.jacobian(rays, torch.zeros(6, dtype=torch.float64))
    d_o, d_d = ray_pose_jacobian(uv, K, T_WC)
    assert d_o.shape == d_d.shape == (9, 3, 6)
    assert torch.allclose(J[:, :3], d_o, atol=1e-12)
    assert torch.allclose(J[:, 3:], d_d, atol=1e-12)


def test_projection_pose_jacobian_matches_autograd():
    gen = torch.Generator().manual_seed(0)
    p_cam = torch.randn(11, 3, generator=gen, dtype=torch.float64) * 0.5
    p_cam[:, 2] += 2.5
    p_world = transform_points(T_WC, p_cam)

    def pixels(xi):
        return project(transform_points(pose_inverse(T_WC @ se3_exp(xi[None])[0]), p_world), K)

    J = torch.autograd.functional.jacobian(pixels, torch.zeros(6, dtype=torch.float64))
    mine = projection_pose_jacobian(p_cam, K)
    assert mine.shape == (11, 2, 6)
    assert torch.allclose(J, mine, atol=1e-9)
    # a small step predicts the pixel motion to second order
    xi = torch.tensor([0.002, -0.001, 0.003, 0.001, 0.002, -0.001], dtype=torch.float64)
    moved = pixels(xi) - pixels(torch.zeros(6, dtype=torch.float64))
    assert (moved - mine @ xi).abs().max() < 0.02 * moved.abs().max()


def test_jacobians_refuse_bad_shapes():
    with pytest.raises(ShapeError):
        ray_pose_jacobian(torch.zeros(3, 3), K, T_WC)
    with pytest.raises(ShapeError):
        ray_pose_jacobian(torch.zeros(3, 2), K, T_WC[:3])
    with pytest.raises(ShapeError):
        projection_pose_jacobian(torch.zeros(3, 2), K)
