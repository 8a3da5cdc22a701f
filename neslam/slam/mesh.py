"""Mesh extraction: marching cubes on the fine SDF, colours from the colour decoder, culling.

Culling keeps what a camera saw: a vertex survives if it projects inside at least one tracked
frame's image (keyframes, or every frame with ``mesh.cull_frames: all``, from their depth kept
every :data:`CULL_STRIDE`-th pixel), in front of the camera, and not more than ``depth_tol``
behind the depth that frame measured there. Grid cells no ray reached decode to arbitrary SDF
values and would otherwise leave floating surfaces. With ``free_space_tol`` > 0 a vertex that
lies more than that in front of a keyframe's depth (space the camera saw through: a floater)
goes too, and so do the connected pieces of fewer than ``min_component`` faces that culling
leaves behind; that test reads the keyframes only, so a frame that never was one stays a
held-out check.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import trimesh
from skimage.measure import marching_cubes

from neslam.errors import ShapeError
from neslam.geometry import depth_visibility
from neslam.slam.threads import thread_map

# the seen test allows depth_tol (10 cm) behind the depth: a pixel every 4th is plenty, and
# a frame costs 1/16 of its depth map (9.6 KB at 320x240 in float16)
CULL_STRIDE = 4


@dataclass
class CullView:
    """A tracked frame as the seen test of culling reads it: camera-to-world ``pose (4, 4)``,
    ``depth (h, w)`` (every :data:`CULL_STRIDE`-th pixel) and ``intrinsics`` of that size."""

    pose: torch.Tensor
    depth: torch.Tensor
    intrinsics: object


def cull_depth(depth: torch.Tensor) -> torch.Tensor:
    """A frame's ``(H, W)`` depth as :class:`CullView` keeps it: ``(ceil(H / s), ceil(W / s))``
    float16 on the CPU, ``s`` = :data:`CULL_STRIDE`."""
    return depth[::CULL_STRIDE, ::CULL_STRIDE].to("cpu", torch.float16)


def cull_views(state, intrinsics) -> list[CullView]:
    """:class:`CullView` of every frame whose depth ``state.cull_depths`` kept (frame index ->
    :func:`cull_depth`), at the pose ``state`` holds for it now (refined ones included);
    ``intrinsics`` are the frames' own."""
    views = []
    for index, d in getattr(state, "cull_depths", {}).items():
        T = state.pose_of(index)
        if T is not None:
            views.append(CullView(T.float(), d.float(),
                                  intrinsics.resize(d.shape[1], d.shape[0])))
    return views


def grid_axes(lo: np.ndarray, hi: np.ndarray, voxel: float) -> list[np.ndarray]:
    """The lattice's float64 coordinates along x, y, z covering ``[lo, hi]`` with step
    ``voxel``."""
    return [np.arange(a, b + 0.5 * voxel, voxel) for a, b in zip(lo, hi)]


def grid_points(lo: np.ndarray, hi: np.ndarray, voxel: float) -> tuple[np.ndarray, tuple]:
    """Lattice points ``(X*Y*Z, 3)`` covering ``[lo, hi]`` with step ``voxel`` and the shape."""
    axes = grid_axes(lo, hi, voxel)
    shape = tuple(len(a) for a in axes)
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    return pts.astype(np.float32), shape


def grid_rows(axes: list[np.ndarray], rows: np.ndarray) -> np.ndarray:
    """Rows ``rows`` (flat lattice indices) of :func:`grid_points` ``(len(rows), 3)`` float32,
    made from the axes alone: the whole lattice is never held (for a room at 3 cm it was 60
    bytes a point at its peak)."""
    X, Y, Z = (len(a) for a in axes)
    i, j, k = rows // (Y * Z), (rows // Z) % Y, rows % Z
    return np.stack([axes[0][i], axes[1][j], axes[2][k]], -1).astype(np.float32)


@torch.no_grad()
def sdf_volume(field, lo, hi, voxel: float, chunk: int = 65536, device="cpu",
               threads: int = 1, decode_mask: np.ndarray | None = None) -> np.ndarray:
    """Fine SDF sampled on the lattice of :func:`grid_points` ``(X, Y, Z)``, chunk by chunk;
    ``threads`` Python threads decode the chunks side by side (the same values). With
    ``decode_mask (X, Y, Z)`` only those points are decoded; the others read as empty space
    (the largest decoded value, at least ``voxel``)."""
    axes = grid_axes(lo, hi, voxel)
    shape = tuple(len(a) for a in axes)
    n = int(np.prod(shape))
    todo = np.arange(n) if decode_mask is None else np.flatnonzero(decode_mask.reshape(-1))
    out = np.full(n, np.nan, dtype=np.float32)

    def decode(s: int) -> None:  # no_grad is per thread
        rows = todo[s:s + chunk]
        with torch.no_grad():
            x = torch.from_numpy(grid_rows(axes, rows)).to(device)
            out[rows] = field.sdf(x, chunk=chunk).cpu().numpy()

    thread_map(decode, list(range(0, len(todo), chunk)), max(1, threads))
    if len(todo) < n:
        out[np.isnan(out)] = max(float(out[todo].max()) if len(todo) else 0.0, voxel)
    return out.reshape(shape)


def seen_lattice(axes: list[np.ndarray], voxel: float, keyframes, depth_tol: float,
                 step: int = 4) -> np.ndarray:
    """``(X, Y, Z)`` bool: lattice points within one ``step``-point cell of a point of the
    coarse lattice (every ``step``-th point) that a keyframe sees. Culling removes every face
    with an unseen vertex, so decoding the SDF elsewhere is wasted; the coarse test is
    widened by the cell's diagonal behind the depth and by one cell around it."""
    from scipy.ndimage import binary_dilation

    coarse = [a[::step] for a in axes]
    shape_c = tuple(len(a) for a in coarse)
    pts = grid_rows(coarse, np.arange(int(np.prod(shape_c))))
    v = torch.from_numpy(pts).to(keyframes[0].pose.device)
    seen = seen_mask(v, keyframes, depth_tol + step * voxel * 3 ** 0.5)
    seen = binary_dilation(seen.cpu().numpy().reshape(shape_c), np.ones((3, 3, 3), bool))
    idx = [np.arange(len(a)) // step for a in axes]
    return seen[np.ix_(*idx)]


def keyframe_visibility(vertices: torch.Tensor, keyframes, depth_tol: float,
                        free_space_tol: float = 0.0,
                        views=None) -> tuple[torch.Tensor, torch.Tensor]:
    """``(seen, floater)`` ``(V,)`` bool of vertices against the keyframes' depth
    (:func:`neslam.geometry.depth_visibility`); ``floater`` is all False when
    ``free_space_tol`` is 0. With ``views`` (:class:`CullView`, or anything with ``pose``,
    ``depth`` and ``intrinsics``) ``seen`` is tested against those instead."""
    if views:
        seen = _visibility(vertices, views, depth_tol, 0.0)[0]
        if free_space_tol <= 0:
            return seen, torch.zeros_like(seen)
        return seen, _visibility(vertices, keyframes, depth_tol, free_space_tol)[1]
    return _visibility(vertices, keyframes, depth_tol, free_space_tol)


def _visibility(vertices: torch.Tensor, keyframes, depth_tol: float,
                free_space_tol: float) -> tuple[torch.Tensor, torch.Tensor]:
    intr = keyframes[0].intrinsics
    if any(kf.intrinsics != intr for kf in keyframes):
        raise ShapeError("keyframes of one map must share their intrinsics")
    poses = torch.stack([kf.pose for kf in keyframes]).to(vertices)
    depths = torch.stack([kf.depth for kf in keyframes]).to(vertices)
    seen, bad = depth_visibility(vertices, poses, depths, intr,
                                 behind_tol=depth_tol,
                                 front_tol=free_space_tol if free_space_tol > 0 else 1e9)
    return seen, bad


def seen_mask(vertices: torch.Tensor, keyframes, depth_tol: float) -> torch.Tensor:
    """``(V,)`` bool: the vertex is seen by at least one keyframe (see module docstring)."""
    return keyframe_visibility(vertices, keyframes, depth_tol)[0]


def small_components(faces: np.ndarray, min_faces: int) -> np.ndarray:
    """``(F,)`` bool: the face belongs to a connected piece of fewer than ``min_faces``."""
    if min_faces <= 1 or len(faces) == 0:
        return np.zeros(len(faces), dtype=bool)
    adjacency = trimesh.graph.face_adjacency(faces)
    labels = trimesh.graph.connected_component_labels(adjacency, node_count=len(faces))
    sizes = np.bincount(labels)
    return sizes[labels] < min_faces


def observed_bounds(keyframes, margin: float) -> tuple[np.ndarray, np.ndarray] | None:
    """AABB of the depth points (every 4th pixel) of ``keyframes`` (or views), grown by
    ``margin``."""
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
                 depth_tol: float = 0.1, chunk: int = 65536, free_space_tol: float = 0.0,
                 min_component: int = 0, stats: dict | None = None,
                 threads: int = 1, views=None) -> trimesh.Trimesh:
    """Coloured, culled triangle mesh of the zero level set (world frame, metres).

    ``views`` (:func:`cull_views`), when given, decide what was seen instead of the
    keyframes; the floater test (``free_space_tol``) still reads the keyframes.

    Returns an empty mesh (no faces) when the SDF has no zero crossing in the seen space.
    ``stats``, when given, receives the face counts of each step (``marching_cubes``,
    ``unseen``, ``floaters``, ``small_components``: faces removed).
    """
    stats = {} if stats is None else stats
    device = field.bounds.device
    fb = field.bounds.cpu().numpy()
    ob = observed_bounds(list(keyframes) + list(views or []), 2 * voxel)
    lo, hi = (fb[0], fb[1]) if ob is None else (np.maximum(ob[0], fb[0]), np.minimum(ob[1], fb[1]))
    if np.any(hi - lo < 2 * voxel):
        return trimesh.Trimesh()
    mask = (seen_lattice(grid_axes(lo, hi, voxel), voxel, views or keyframes, depth_tol)
            if cull and keyframes else None)
    vol = sdf_volume(field, lo, hi, voxel, chunk, device, threads, mask)
    if not (vol.min() < 0 < vol.max()):
        return trimesh.Trimesh()
    verts, faces, _, _ = marching_cubes(vol, level=0.0, spacing=(voxel,) * 3)
    verts = verts + lo[None]
    stats["marching_cubes"] = int(len(faces))
    v = torch.from_numpy(verts.astype(np.float32)).to(device)
    if cull and keyframes:
        seen, bad = keyframe_visibility(v, keyframes, depth_tol, free_space_tol, views)
        seen, bad = seen.cpu().numpy(), bad.cpu().numpy()
        unseen = ~seen[faces].all(axis=1)
        floating = bad[faces].any(axis=1) & ~unseen
        keep = ~(unseen | floating)
        small = np.zeros_like(keep)
        small[keep] = small_components(faces[keep], min_component)
        keep &= ~small
        stats.update(unseen=int(unseen.sum()), floaters=int(floating.sum()),
                     small_components=int(small.sum()))
        faces = faces[keep]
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


def mesh_from_config(field, keyframes, cfg, voxel: float | None = None,
                     stats: dict | None = None, state=None) -> trimesh.Trimesh:
    """:func:`extract_mesh` with a run's ``SLAMConfig`` settings (``mesh.*``, the finish's
    threads); ``voxel`` overrides ``mesh.voxel``. ``state`` (the run's ``RunState``) gives the
    views of ``mesh.cull_frames: all``."""
    from neslam.slam.threads import thread_count

    m = cfg.mesh
    views = (cull_views(state, keyframes[0].intrinsics)
             if m.cull_frames == "all" and state is not None and keyframes else None)
    return extract_mesh(field, keyframes, m.voxel if voxel is None else voxel, m.cull,
                        m.depth_tol, m.chunk, m.free_space_tol, m.min_component, stats,
                        threads=thread_count(cfg.output.threads), views=views)
