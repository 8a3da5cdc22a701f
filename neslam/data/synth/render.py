"""Ray casting and Lambertian shading of a :class:`~neslam.data.synth.scene.Scene`.

One ray per pixel through the pixel centre (:func:`neslam.geometry.ray_directions`);
depth is camera z, not ray length. Embree does the intersection when available.
"""

from __future__ import annotations

import numpy as np
import torch

from neslam.data.synth.scene import Scene
from neslam.geometry import Intrinsics, ray_directions
from neslam.geometry.raycast import make_intersector


def camera_rays(intr: Intrinsics, T_wc: np.ndarray,
                dirs_cam: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """World ray origins and directions ``(H*W, 3)`` float64, row-major pixel order.

    Directions have camera z = 1 (:func:`neslam.geometry.ray_directions`); pass that
    ``(H*W, 3)`` array as ``dirs_cam`` to skip recomputing it every frame.
    """
    if dirs_cam is None:
        dirs_cam = ray_directions(intr, dtype=torch.float64).reshape(-1, 3).numpy()
    T = np.asarray(T_wc, np.float64)
    R = T[:3, :3]
    # Written out rather than a matmul: a threaded BLAS call for a (N, 3) x (3, 3) product
    # is slower than this on a busy machine.
    d = dirs_cam[:, 0:1] * R[:, 0] + dirs_cam[:, 1:2] * R[:, 1] + dirs_cam[:, 2:3] * R[:, 2]
    return np.broadcast_to(T[:3, 3], dirs_cam.shape), d


def sample_texture(textures: np.ndarray, tex: np.ndarray, u: np.ndarray,
                   v: np.ndarray) -> np.ndarray:
    """Bilinear, wrapping lookup: textures ``(M, S, S, 3)``, per-sample index/texel coords
    ``(n,)`` (u = column, v = row, texel centres at +0.5) -> ``(n, 3)``."""
    S = textures.shape[1]
    u, v = u - 0.5, v - 0.5
    u0, v0 = np.floor(u), np.floor(v)
    fu, fv = (u - u0)[:, None].astype(np.float32), (v - v0)[:, None].astype(np.float32)
    c0, r0 = u0.astype(np.int64) % S, v0.astype(np.int64) % S
    c1, r1 = (c0 + 1) % S, (r0 + 1) % S
    top = textures[tex, r0, c0] * (1 - fu) + textures[tex, r0, c1] * fu
    bot = textures[tex, r1, c0] * (1 - fu) + textures[tex, r1, c1] * fu
    return top * (1 - fv) + bot * fv


def shade(scene: Scene, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Lambertian irradiance ``(n,)`` at world points with normals facing the viewer."""
    L = scene.light
    lam = np.clip(normals @ L.direction, 0, None)
    to_p = L.point_position - points
    dist = np.linalg.norm(to_p, axis=1)
    lam_p = np.clip((normals * to_p).sum(1) / np.maximum(dist, 1e-6), 0, None)
    atten = 1.0 / (1.0 + (dist / L.point_falloff) ** 2)
    return L.ambient + L.diffuse * lam + L.point_power * lam_p * atten


class Renderer:
    """Renders views of one scene at one camera; holds the intersector and camera rays."""

    def __init__(self, scene: Scene, intr: Intrinsics):
        self.scene, self.intr = scene, intr
        self.intersector, self.backend = make_intersector(scene.mesh)
        self.dirs_cam = ray_directions(intr, dtype=torch.float64).reshape(-1, 3).numpy()

    def __call__(self, T_wc: np.ndarray) -> dict:
        return render_frame(self.scene, self.intersector, T_wc, self.intr, self.dirs_cam)


def render_frame(scene: Scene, intersector, T_wc: np.ndarray, intr: Intrinsics,
                 dirs_cam: np.ndarray | None = None) -> dict:
    """Render one view.

    Args:
        T_wc: ``(4, 4)`` camera-to-world, OpenCV camera frame.
        dirs_cam: optional cached camera-frame rays, see :func:`camera_rays`.

    Returns:
        dict with ``color`` ``(H, W, 3)`` float32 in [0, 1], ``depth`` ``(H, W)`` float32
        metres (0 where a ray hits nothing), ``face`` ``(H, W)`` int64 (-1 = miss).
    """
    H, W = intr.height, intr.width
    o, d = camera_rays(intr, T_wc, dirs_cam)
    tri, ray, loc = intersector.intersects_id(o, d, multiple_hits=False, return_locations=True)
    depth = np.zeros(H * W, np.float64)
    depth[ray] = (loc - o[ray]) @ np.asarray(T_wc, np.float64)[:3, 2]
    face = np.full(H * W, -1, np.int64)
    face[ray] = tri

    n = scene.mesh.face_normals[tri]
    n = np.where(((n * d[ray]).sum(1) > 0)[:, None], -n, n)  # face the camera
    axes, sign = scene.face_axes[tri], scene.face_sign[tri]
    coord = np.take_along_axis(loc, axes, 1) * sign - scene.face_origin[tri]
    coord = coord * scene.face_scale[tri]
    albedo = sample_texture(scene.textures, scene.face_texture[tri], coord[:, 0], coord[:, 1])
    color = np.zeros((H * W, 3), np.float32)
    color[ray] = np.clip(albedo * shade(scene, loc, n)[:, None], 0, 1)
    return {"color": color.reshape(H, W, 3), "depth": depth.reshape(H, W).astype(np.float32),
            "face": face.reshape(H, W)}
