"""SE(3) poses on ``kornia.geometry.liegroup``.

Conventions used everywhere in neslam:

* A pose is a camera-to-world ``(..., 4, 4)`` matrix ``T_wc`` (x_world = T_wc @ x_cam).
* The camera frame is **OpenCV**: x right, y down, z forward (looking along +z).
  The **OpenGL** / NeRF frame is x right, y up, z backward. :func:`convert_camera_convention`
  is the one place the two meet.
* Tangent vectors are ``(..., 6) = [v, w]``: translation part first, rotation vector last
  (kornia's ``Se3`` order).
* Quaternions in files (TUM) are ``(x, y, z, w)``; kornia wants ``(w, x, y, z)``; the two
  helpers below take and give TUM order.
"""

from __future__ import annotations

import numpy as np
import torch
from kornia.geometry.conversions import (
    quaternion_to_rotation_matrix,
    rotation_matrix_to_quaternion,
)
from kornia.geometry.liegroup import Se3, So3

from neslam.errors import ShapeError

# Flip of the y and z camera axes; its own inverse.
_CV_GL = torch.diag(torch.tensor([1.0, -1.0, -1.0, 1.0]))


def _no_leak(out: torch.Tensor, inp: torch.Tensor) -> torch.Tensor:
    # kornia's liegroups store their data as nn.Parameter, so results require grad even for
    # constant inputs; detach them then, or every pose would drag a graph along.
    return out if inp.requires_grad else out.detach()


def _check_mat(T: torch.Tensor, name: str = "T") -> None:
    if T.shape[-2:] != (4, 4):
        raise ShapeError(f"{name} must be (..., 4, 4), got {tuple(T.shape)}")


def se3_exp(xi: torch.Tensor) -> torch.Tensor:
    """Exponential map ``(B, 6) -> (B, 4, 4)``; ``xi = [v, w]``."""
    if xi.shape[-1] != 6:
        raise ShapeError(f"se3 tangent must be (..., 6), got {tuple(xi.shape)}")
    batch = xi.shape[:-1]
    return _no_leak(Se3.exp(xi.reshape(-1, 6)).matrix().reshape(*batch, 4, 4), xi)


def se3_log(T: torch.Tensor) -> torch.Tensor:
    """Logarithm ``(B, 4, 4) -> (B, 6)``."""
    _check_mat(T)
    batch = T.shape[:-2]
    return _no_leak(Se3.from_matrix(T.reshape(-1, 4, 4)).log().reshape(*batch, 6), T)


def so3_exp(w: torch.Tensor) -> torch.Tensor:
    """Rotation vector ``(B, 3)`` to rotation matrix ``(B, 3, 3)``."""
    batch = w.shape[:-1]
    return _no_leak(So3.exp(w.reshape(-1, 3)).matrix().reshape(*batch, 3, 3), w)


def so3_log(R: torch.Tensor) -> torch.Tensor:
    """Rotation matrix ``(B, 3, 3)`` to rotation vector ``(B, 3)``."""
    batch = R.shape[:-2]
    return _no_leak(So3.from_matrix(R.reshape(-1, 3, 3)).log().reshape(*batch, 3), R)


def make_pose(R: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """``(B, 3, 3)``, ``(B, 3)`` -> ``(B, 4, 4)``."""
    T = torch.zeros(*R.shape[:-2], 4, 4, dtype=R.dtype, device=R.device)
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def pose_inverse(T: torch.Tensor) -> torch.Tensor:
    """Closed-form inverse of rigid transforms ``(..., 4, 4)``."""
    _check_mat(T)
    R = T[..., :3, :3]
    t = T[..., :3, 3:]
    Rt = R.transpose(-1, -2)
    return make_pose(Rt, (-Rt @ t)[..., 0])


def compose(*Ts: torch.Tensor) -> torch.Tensor:
    """``compose(A, B, C) = A @ B @ C``."""
    out = Ts[0]
    for T in Ts[1:]:
        out = out @ T
    return out


def relative_pose(T_w_a: torch.Tensor, T_w_b: torch.Tensor) -> torch.Tensor:
    """``T_a_b``: maps points of camera b into camera a."""
    return pose_inverse(T_w_a) @ T_w_b


def pose_distance(T_a: torch.Tensor, T_b: torch.Tensor) -> tuple[float, float]:
    """Distance of two poses ``(4, 4)``: camera centres apart (m), and the rotation angle of
    ``T_a^-1 T_b`` (deg), both in float64. The centre distance, not the norm of
    ``se3_log(T_a^-1 T_b)``'s ``v = V(w)^-1 t``: that one scales the displacement by a factor
    that depends on the rotation, so the jump limits in metres would mean less at fast turns."""
    for name, T in (("T_a", T_a), ("T_b", T_b)):
        if T.shape != (4, 4):
            raise ShapeError(f"{name} must be (4, 4), got {tuple(T.shape)}")
    T_a, T_b = T_a.double(), T_b.to(device=T_a.device, dtype=torch.float64)
    angle = float(so3_log((T_a[:3, :3].transpose(0, 1) @ T_b[:3, :3])[None])[0].norm())
    return float(torch.linalg.norm(T_b[:3, 3] - T_a[:3, 3])), float(np.degrees(angle))


def quat_xyzw_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """TUM-order quaternions ``(..., 4)`` to rotations ``(..., 3, 3)``."""
    if q.shape[-1] != 4:
        raise ShapeError(f"quaternion must be (..., 4), got {tuple(q.shape)}")
    return quaternion_to_rotation_matrix(q[..., [3, 0, 1, 2]])


def matrix_to_quat_xyzw(R: torch.Tensor) -> torch.Tensor:
    """Rotations ``(..., 3, 3)`` to TUM-order unit quaternions ``(..., 4)`` with w >= 0."""
    q = rotation_matrix_to_quaternion(R.contiguous())[..., [1, 2, 3, 0]]
    return torch.where(q[..., 3:4] < 0, -q, q)


def tum_to_matrix(txyz_qxyzw: torch.Tensor) -> torch.Tensor:
    """``(..., 7) = [tx ty tz qx qy qz qw]`` to ``(..., 4, 4)``."""
    return make_pose(quat_xyzw_to_matrix(txyz_qxyzw[..., 3:]), txyz_qxyzw[..., :3])


def matrix_to_tum(T: torch.Tensor) -> torch.Tensor:
    """``(..., 4, 4)`` to ``(..., 7) = [tx ty tz qx qy qz qw]``."""
    _check_mat(T)
    return torch.cat([T[..., :3, 3], matrix_to_quat_xyzw(T[..., :3, :3])], dim=-1)


def convert_camera_convention(T_wc: torch.Tensor, src: str, dst: str) -> torch.Tensor:
    """Re-express camera-to-world poses between ``'opencv'`` and ``'opengl'`` camera frames."""
    for name in (src, dst):
        if name not in ("opencv", "opengl"):
            raise ValueError(f"camera convention must be 'opencv' or 'opengl', got '{name}'")
    _check_mat(T_wc, "T_wc")
    if src == dst:
        return T_wc
    return T_wc @ _CV_GL.to(T_wc)


def look_at(eye, target, roll: float = 0.0, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """Camera-to-world ``(4, 4)`` float64 (OpenCV camera) at ``eye`` looking at ``target``.

    ``roll`` (radians) turns the camera about its viewing axis; ``up`` is the world up.
    """
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    if np.linalg.norm(x) < 1e-8:
        raise ValueError("look_at: view direction parallel to the up vector")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)  # image y points down, as in OpenCV
    c, s = np.cos(roll), np.sin(roll)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], 1) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    T[:3, 3] = eye
    return T


def orthonormalize(T: torch.Tensor) -> torch.Tensor:
    """Nearest rigid transforms ``(..., 4, 4)``: rotation projected onto SO(3) by SVD.

    Poses chained in float32 (motion models, OpenCV results) drift out of SO(3); projecting
    each stored pose keeps that error at rounding level.
    """
    _check_mat(T)
    U, _, Vh = torch.linalg.svd(T[..., :3, :3].double())
    # flip the last singular direction where needed so det(R) = +1, not a reflection
    d = torch.sign(torch.det(U @ Vh))
    U = torch.cat([U[..., :, :2], U[..., :, 2:] * d[..., None, None]], dim=-1)
    return make_pose((U @ Vh).to(T.dtype), T[..., :3, 3])


def is_valid_pose(T: torch.Tensor, atol: float = 1e-3) -> torch.Tensor:
    """Per-pose check ``(...,)``: finite, orthonormal rotation with det +1, last row [0 0 0 1]."""
    _check_mat(T)
    finite = torch.isfinite(T).flatten(-2).all(-1)
    Tz = torch.nan_to_num(T)
    R = Tz[..., :3, :3]
    eye = torch.eye(3, dtype=T.dtype, device=T.device)
    ortho = ((R @ R.transpose(-1, -2) - eye).abs().flatten(-2).amax(-1) < atol) & (
        (torch.linalg.det(R) - 1).abs() < atol
    )
    bottom = torch.tensor([0, 0, 0, 1], dtype=T.dtype, device=T.device)
    last = (Tz[..., 3, :] - bottom).abs().amax(-1) < atol
    return finite & ortho & last


class PoseParameter(torch.nn.Module):
    """A batch of poses an optimiser can update: ``T = T_base @ exp(scale * delta)``.

    ``delta`` ``(B, 6)`` starts at zero, so a step is a small right (camera-frame)
    perturbation, which keeps Adam well conditioned whatever the base pose.
    ``scale`` ``(6,)`` (``[v, w]`` order, default ones) sets each coordinate's step per unit
    of ``delta``: Adam takes steps of about its lr in every coordinate, so this is how
    translation (metres) and rotation (radians) get different step sizes.
    Call :meth:`rebase` to fold the update into the base and zero ``delta``.
    """

    def __init__(self, T_base: torch.Tensor, scale=None):
        super().__init__()
        _check_mat(T_base, "T_base")
        if T_base.dim() == 2:
            T_base = T_base[None]
        self.register_buffer("T_base", T_base.detach().clone())
        self.delta = torch.nn.Parameter(torch.zeros(T_base.shape[0], 6, dtype=T_base.dtype,
                                                    device=T_base.device))
        sc = torch.ones(6) if scale is None else torch.as_tensor(scale, dtype=T_base.dtype)
        if sc.shape != (6,) or not torch.isfinite(sc).all():
            raise ShapeError(f"scale must be 6 finite numbers, got {tuple(sc.shape)}")
        self.register_buffer("scale", sc.to(T_base))

    def forward(self) -> torch.Tensor:
        """Current poses ``(B, 4, 4)``."""
        return self.T_base @ se3_exp(self.delta * self.scale)

    @torch.no_grad()
    def rebase(self) -> None:
        self.T_base.copy_(self.forward())
        self.delta.zero_()

    @torch.no_grad()
    def set(self, T: torch.Tensor) -> None:
        self.T_base.copy_(T.reshape(self.T_base.shape))
        self.delta.zero_()
