"""Mesh extraction: marching cubes on the fine SDF, colours from the colour decoder, culling.

Culling keeps what a camera saw: a vertex survives if it projects inside at least one
keyframe's image, in front of the camera, and not more than ``depth_tol`` behind the depth that
keyframe measured there. Grid cells no ray reached decode to arbitrary SDF values and would
otherwise leave floating surfaces.
"""

from __future__ import annotations

import numpy as np
import torch
import trimesh
from skimage.measure import marching_cubes

from neslam.geometry import in_frustum, world_to_pixels


def grid_points(lo: np.ndarray, hi: np.ndarray, voxel: float) -> tuple[np.ndarray, tuple]:
    """Lattice points ``(X*Y*Z, 3)`` covering ``[lo, hi]`` with step ``voxel`` and the shape."""
    axes = [np.arange(a, b + 0.5 * voxel, voxel) for a, b in zip(lo, hi)]
    shape = tuple(len(a) for a in axes)
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    return pts.astype(np.float32), shape


@torch.no_grad()
def sdf_volume(field, lo, hi, voxel: float, chunk: int = 65536, device="cpu") -> np.ndarray:
    """Fine SDF sampled on the lattice of :func:`grid_points` ``(X, Y, Z)``."""
    pts, shape = grid_points(lo, hi, voxel)
    x = torch.from_numpy(pts).to(device)
    return field.sdf(x, chunk=chunk).reshape(shape).cpu().numpy()


@torch.no_grad()
def seen_mask(
    vertices: torch.Tensor, keyframes, depth_tol: float, chunk: int = 200_000
) -> torch.Tensor:
    """``(V,)`` bool: the vertex is seen by at least one keyframe (see module docstring)."""
    seen = torch.zeros(vertices.shape[0], dtype=torch.bool, device=vertices.device)
    for kf in keyframes:
        intr = kf.intrinsics
        K = intr.matrix_tensor(vertices.device, vertices.dtype)
        T = kf.pose.to(vertices)
        for s in range(0, vertices.shape[0], chunk):
            v = vertices[s : s + chunk]
            uv, z = world_to_pixels(v[None], K, T[None])
            uv, z = uv[0], z[0]
            inside = in_frustum(uv, z, intr.width, intr.height)
            u = uv[:, 0].round().long().clamp(0, intr.width - 1)
            r = uv[:, 1].round().long().clamp(0, intr.height - 1)
            d = kf.depth.to(vertices)[r, u]
            ok = inside & (d > 0) & (z <= d + depth_tol)
            seen[s : s + chunk] |= ok
    return seen


def observed_bounds(keyframes, margin: float) -> tuple[np.ndarray, np.ndarray] | None:
    """AABB of all keyframe depth points (every 4th pixel), grown by ``margin``."""
    from neslam.geometry import depth_to_world_points

    lo, hi = None, None
    for kf in keyframes:
        d = kf.depth[::4, ::4]
        intr = kf.intrinsics.resize(d.shape[1], d.shape[0])
        K = intr.matrix_tensor(d.device, kf.pose.dtype)
        pts = depth_to_world_points(d[None, None].to(kf.pose.dtype), K, kf.pose[None])[0]
        pts = pts[d.reshape(-1) > 0]
        if pts.numel() == 0:
            continue
        a, b = pts.min(0).values.cpu().numpy(), pts.max(0).values.cpu().numpy()
        lo = a if lo is None else np.minimum(lo, a)
        hi = b if hi is None else np.maximum(hi, b)
    if lo is None:
        return None
    return lo - margin, hi + margin


def extract_mesh(field, keyframes, voxel: float = 0.04, cull: bool = True,
                 depth_tol: float = 0.1, chunk: int = 65536) -> trimesh.Trimesh:
    """Coloured, culled triangle mesh of the zero level set (world frame, metres).

    Returns an empty mesh (no faces) when the SDF has no zero crossing in the seen space.
    """
    device = field.bounds.device
    fb = field.bounds.cpu().numpy()
    ob = observed_bounds(keyframes, 2 * voxel)
    lo, hi = (fb[0], fb[1]) if ob is None else (np.maximum(ob[0], fb[0]), np.minimum(ob[1], fb[1]))
    if np.any(hi - lo < 2 * voxel):
        return trimesh.Trimesh()
    vol = sdf_volume(field, lo, hi, voxel, chunk, device)
    if not (vol.min() < 0 < vol.max()):
        return trimesh.Trimesh()
    verts, faces, _, _ = marching_cubes(vol, level=0.0, spacing=(voxel,) * 3)
    verts = verts + lo[None]
    v = torch.from_numpy(verts.astype(np.float32)).to(device)
    if cull and keyframes:
        keep = seen_mask(v, keyframes, depth_tol).cpu().numpy()
        face_ok = keep[faces].all(axis=1)
        faces = faces[face_ok]
        used = np.unique(faces)
        remap = -np.ones(len(verts), dtype=np.int64)
        remap[used] = np.arange(len(used))
        verts, faces, v = verts[used], remap[faces], v[torch.from_numpy(used).to(device)]
    if len(faces) == 0:
        return trimesh.Trimesh()
    with torch.no_grad():
        rgb = field.color(v, chunk=chunk).clamp(0, 1).cpu().numpy()
    colors = np.concatenate([(rgb * 255 + 0.5).astype(np.uint8),
                             np.full((len(rgb), 1), 255, np.uint8)], axis=1)
    return trimesh.Trimesh(vertices=verts, faces=faces, vertex_colors=colors, process=False)
