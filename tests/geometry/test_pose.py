import math

import pytest
import torch
from scipy.spatial.transform import Rotation

from neslam.errors import ShapeError
from neslam.geometry import (
    PoseParameter,
    convert_camera_convention,
    is_valid_pose,
    make_pose,
    matrix_to_quat_xyzw,
    matrix_to_tum,
    pose_distance,
    pose_inverse,
    quat_xyzw_to_matrix,
    relative_pose,
    se3_exp,
    se3_log,
    so3_exp,
    so3_log,
    tum_to_matrix,
)


def random_poses(n, dtype=torch.float64):
    xi = torch.randn(n, 6, dtype=dtype)
    xi[:, 3:] *= 0.8
    return se3_exp(xi)


def test_exp_log_round_trip():
    xi = torch.randn(16, 6, dtype=torch.float64) * 0.7
    assert torch.allclose(se3_log(se3_exp(xi)), xi, atol=1e-9)
    T = random_poses(16)
    assert torch.allclose(se3_exp(se3_log(T)), T, atol=1e-9)
    w = torch.randn(8, 3, dtype=torch.float64)
    w = w / w.norm(dim=-1, keepdim=True) * 2.0
    assert torch.allclose(so3_log(so3_exp(w)), w, atol=1e-9)


def test_exp_rotation_matches_scipy():
    w = torch.randn(10, 3, dtype=torch.float64)
    ref = torch.tensor(Rotation.from_rotvec(w.numpy()).as_matrix())
    assert torch.allclose(so3_exp(w), ref, atol=1e-10)
    # translation part first: pure-translation tangent is a pure translation
    T = se3_exp(torch.tensor([[1.0, 2.0, 3.0, 0, 0, 0]], dtype=torch.float64))
    assert torch.allclose(T[0, :3, 3], torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64))


def test_inverse_compose_relative():
    T = random_poses(8)
    eye = torch.eye(4, dtype=torch.float64).expand(8, 4, 4)
    assert torch.allclose(T @ pose_inverse(T), eye, atol=1e-10)
    assert torch.allclose(pose_inverse(T), torch.linalg.inv(T), atol=1e-10)
    A, B = T[:4], T[4:]
    assert torch.allclose(A @ relative_pose(A, B), B, atol=1e-10)


def test_quaternion_order_matches_scipy():
    q = torch.randn(12, 4, dtype=torch.float64)
    q = q / q.norm(dim=-1, keepdim=True)
    ref = torch.tensor(Rotation.from_quat(q.numpy()).as_matrix())  # scipy is xyzw
    assert torch.allclose(quat_xyzw_to_matrix(q), ref, atol=1e-10)
    back = matrix_to_quat_xyzw(ref)
    sign = torch.sign((back * q).sum(-1, keepdim=True))
    assert torch.allclose(back, q * sign, atol=1e-8)
    assert (back[:, 3] >= 0).all()


def test_tum_round_trip():
    T = random_poses(5)
    assert torch.allclose(tum_to_matrix(matrix_to_tum(T)), T, atol=1e-9)


def test_camera_convention_round_trip_and_meaning():
    T = random_poses(3)
    gl = convert_camera_convention(T, "opencv", "opengl")
    assert torch.allclose(convert_camera_convention(gl, "opengl", "opencv"), T)
    # OpenCV looks along +z; OpenGL along -z: the same world viewing direction
    assert torch.allclose(T[:, :3, 2], -gl[:, :3, 2])
    assert torch.allclose(T[:, :3, 3], gl[:, :3, 3])
    with pytest.raises(ValueError, match="convention"):
        convert_camera_convention(T, "opencv", "blender")


def test_is_valid_pose_flags_bad_poses():
    T = random_poses(4)
    T[1, 0, 0] = float("nan")
    T[2, :3, :3] *= 2.0
    T[3, 3, 0] = 1.0
    assert is_valid_pose(T).tolist() == [True, False, False, False]
    with pytest.raises(ShapeError):
        is_valid_pose(torch.eye(3))


def test_pose_parameter_optimises_to_target():
    target = random_poses(1)[0].float()
    start = target @ se3_exp(torch.tensor([[0.05, -0.03, 0.02, 0.03, -0.02, 0.04]]))[0]
    p = PoseParameter(start)
    opt = torch.optim.Adam(p.parameters(), lr=1e-2)
    for _ in range(300):
        opt.zero_grad()
        loss = (p()[0] - target).pow(2).sum()
        loss.backward()
        opt.step()
    p.rebase()
    assert torch.allclose(p()[0], target, atol=1e-3)
    assert torch.count_nonzero(p.delta) == 0


def test_make_pose_shapes():
    R = so3_exp(torch.randn(2, 3))
    T = make_pose(R, torch.randn(2, 3))
    assert T.shape == (2, 4, 4) and is_valid_pose(T).all()


def test_orthonormalize_projects_onto_se3():
    from neslam.geometry import orthonormalize

    T = random_poses(4)
    noisy = T.clone()
    noisy[:, :3, :3] += 1e-3 * torch.randn(4, 3, 3, dtype=torch.float64)
    assert not is_valid_pose(noisy, atol=1e-5).any()
    fixed = orthonormalize(noisy)
    assert is_valid_pose(fixed, atol=1e-9).all()
    assert torch.allclose(fixed, T, atol=5e-3)
    assert torch.allclose(orthonormalize(T), T, atol=1e-10)  # a rigid pose is a fixed point


def test_pose_parameter_scale_sets_each_coordinates_step():
    p = PoseParameter(torch.eye(4, dtype=torch.float64), scale=[0.1, 0.1, 0.1, 1, 1, 1])
    with torch.no_grad():
        p.delta[:] = torch.tensor([[1.0, 0, 0, 0, 0, 0]], dtype=torch.float64)
    t = p()[0, :3, 3].detach()
    torch.testing.assert_close(t, torch.tensor([0.1, 0, 0], dtype=torch.float64))
    with torch.no_grad():
        p.delta[:] = torch.tensor([[0, 0, 0, 0, 0, 0.2]], dtype=torch.float64)
    R = p()[0, :3, :3].detach()
    assert abs(float(torch.atan2(R[1, 0], R[0, 0])) - 0.2) < 1e-9
    with pytest.raises(ShapeError):
        PoseParameter(torch.eye(4), scale=[1, 1, 1])


def test_pose_distance_against_scipy_and_centres():
    gen = torch.Generator().manual_seed(3)
    for _ in range(5):
        T_a, T_b = random_poses(2)
        angle = Rotation.from_matrix((T_a[:3, :3].T @ T_b[:3, :3]).numpy()).magnitude()
        dt, dr = pose_distance(T_a, T_b)
        assert dt == pytest.approx(float((T_b[:3, 3] - T_a[:3, 3]).norm()), abs=1e-12)
        assert dr == pytest.approx(float(torch.rad2deg(torch.tensor(angle))), abs=1e-6)
        # a change of world frame moves both poses alike (rules out world-frame quantities
        # such as the distance of the two translations' norms)
        W = se3_exp(torch.randn(1, 6, generator=gen, dtype=torch.float64))[0]
        assert pose_distance(W @ T_a, W @ T_b) == pytest.approx((dt, dr), abs=1e-6)
        # mixed dtypes: computed in float64 whichever comes first
        assert pose_distance(T_a.float(), T_b) == pytest.approx(pose_distance(T_b, T_a.float()))
    # the first check above rules out |v| of se3_log: with rotation, |v| != centre distance
    # (1 rad about z with 1 m along x: |v| = 1 / sinc(1/2) = 1.043 m)
    T_b = make_pose(so3_exp(torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64))[0],
                    torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64))
    xi = se3_log(T_b[None])[0]
    assert float(xi[:3].norm()) == pytest.approx(0.5 / math.sin(0.5), abs=1e-6)
    assert pose_distance(torch.eye(4, dtype=torch.float64), T_b)[0] == pytest.approx(1.0)
    T = make_pose(so3_exp(torch.tensor([[0.0, 0.0, 0.3]]))[0], torch.tensor([5.0, -2.0, 1.0]))
    T2 = make_pose(so3_exp(torch.tensor([[0.0, 0.0, 0.8]]))[0], T[:3, 3])
    dt, dr = pose_distance(T, T2)  # a pure turn about the camera centre
    assert dt == 0.0 and dr == pytest.approx(28.6478897, abs=1e-4)
    for bad in ((torch.eye(3), torch.eye(4)), (torch.eye(4), torch.eye(4)[None])):
        with pytest.raises(ShapeError):
            pose_distance(*bad)
