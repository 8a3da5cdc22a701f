"""Ray casting of triangle meshes: first-hit depth images of a mesh seen from a pose.

Used to render ground-truth depth (synthetic scenes, visibility culling of GT meshes).
Embree (``embreex``) does the intersection when installed; trimesh's pure-Python
intersector is the slow fallback.
"""

from __future__ import annotations

import warnings

import numpy as np
import torch
import trimesh

from neslam.geometry.camera import Intrinsics, pixel_grid
from neslam.geometry.projection import pixel_rays, world_to_pixels


def make_intersector(mesh: trimesh.Trimesh):
    """``(intersector, backend)``; backend is ``"embree"`` or ``"triangle"`` (slow fallback)."""
    if trimesh.ray.has_embree:
        from trimesh.ray.ray_pyembree import RayMeshIntersector

        return RayMeshIntersector(mesh), "embree"
    warnings.warn("embreex not available: ray casting falls back to trimesh's slow "
                  "pure-Python intersector", stacklevel=2)  # pragma: no cover
    from trimesh.ray.ray_triangle import RayMeshIntersector  # pragma: no cover

    return RayMeshIntersector(mesh), "triangle"  # pragma: no cover


def cast_mesh(mesh: trimesh.Trimesh, T_wc: np.ndarray, intrinsics: Intrinsics,
              intersector=None) -> dict[str, np.ndarray]:
    """First hits of the pixel rays of ``intrinsics`` at ``T_wc`` ``(4, 4)`` on ``mesh``.

    Returns ``depth`` ``(H, W)`` (camera z, metres, 0 = no hit), ``face`` ``(H, W)`` (hit
    triangle, -1 = none), ``points`` ``(H, W, 3)`` world hit points and ``dirs`` ``(H, W, 3)``
    the world ray directions (camera z = 1). Pass an ``intersector`` from
    :func:`make_intersector` to reuse it across views.
    """
    K = intrinsics.matrix_tensor(dtype=torch.float64)
    T = torch.as_tensor(np.asarray(T_wc, dtype=np.float64))
    H, W = intrinsics.height, intrinsics.width
    uv = pixel_grid(H, W, dtype=torch.float64).reshape(-1, 2)
    origins, dirs = pixel_rays(uv, K, T)
    o, d = origins[0].numpy(), dirs[0].numpy()
    depth, face = np.zeros(H * W), np.full(H * W, -1, dtype=np.int64)
    points = np.zeros((H * W, 3))
    if len(mesh.faces):
        if intersector is None:
            intersector, _ = make_intersector(mesh)
        locs, ray_idx, tri_idx = intersector.intersects_location(o, d, multiple_hits=False)
        if len(ray_idx):
            _, z = world_to_pixels(torch.from_numpy(locs)[None], K, T)
            depth[ray_idx], face[ray_idx], points[ray_idx] = z[0].numpy(), tri_idx, locs
    return {"depth": depth.reshape(H, W), "face": face.reshape(H, W),
            "points": points.reshape(H, W, 3), "dirs": d.reshape(H, W, 3)}


def render_mesh_depth(mesh: trimesh.Trimesh, T_wc: np.ndarray, intrinsics: Intrinsics,
                      intersector=None) -> np.ndarray:
    """Depth ``(H, W)`` (camera z, metres, 0 = no hit) of ``mesh`` seen from ``T_wc`` ``(4, 4)``.

    Pass an ``intersector`` from :func:`make_intersector` to reuse it across frames.
    """
    return cast_mesh(mesh, T_wc, intrinsics, intersector)["depth"]
