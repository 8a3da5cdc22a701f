"""Mesh reconstruction metrics: accuracy, completion and completion ratio.

Both meshes are sampled uniformly on their surface (seeded) and compared with nearest
neighbour distances (scipy cKDTree):

* accuracy (cm): mean distance of reconstruction samples to the GT samples;
* completion (cm): mean distance of GT samples to the reconstruction samples;
* completion ratio (%): share of GT samples closer than ``threshold`` to the reconstruction.

Optionally the GT samples are first culled to what the cameras saw, so that completion does
not punish a reconstruction for walls no frame looked at.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

from neslam.errors import DataError, ShapeError
from neslam.geometry import Intrinsics, in_frustum, world_to_pixels
from neslam.geometry.raycast import render_mesh_depth
from neslam.logs import progress_bar


def load_mesh(path: str | Path) -> trimesh.Trimesh:
    """Read a triangle mesh; DataError naming the file if missing, unreadable or empty."""
    path = Path(path)
    if not path.is_file():
        raise DataError("mesh file not found", path)
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as e:  # trimesh raises many types for corrupt files
        raise DataError(f"cannot read mesh: {e}", path) from None
    return check_mesh(mesh, path)


def check_mesh(mesh, name: object = "mesh") -> trimesh.Trimesh:
    """Return ``mesh`` if it is a Trimesh with faces of non-zero area, else raise DataError."""
    if not isinstance(mesh, trimesh.Trimesh):
        raise DataError(f"expected a triangle mesh, got {type(mesh).__name__}", name)
    if len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        raise DataError("mesh has no faces", name)
    if not np.isfinite(mesh.vertices).all():
        raise DataError("mesh has non-finite vertices", name)
    if not mesh.area > 0:
        raise DataError("mesh has zero surface area", name)
    return mesh


def sample_surface(mesh: trimesh.Trimesh, n: int, seed: int = 0) -> np.ndarray:
    """``(n, 3)`` points uniform on the surface (area weighted), reproducible for a seed."""
    pts, _ = trimesh.sample.sample_surface(mesh, int(n), seed=seed)
    return np.asarray(pts, dtype=np.float64)


def nearest_distances(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """``(N,)`` distance of each ``src (N, 3)`` point to its nearest ``dst (M, 3)`` point."""
    d, _ = cKDTree(dst).query(src, k=1, workers=-1)
    return d


def visible_mask(points: np.ndarray, poses: np.ndarray, intrinsics: Intrinsics,
                 depths: np.ndarray | None = None, mesh: trimesh.Trimesh | None = None,
                 tol: float = 0.05, max_width: int = 160) -> np.ndarray:
    """``(N,)`` True for points seen unoccluded in at least one frame.

    Poses ``(F, 4, 4)`` are camera-to-world, OpenCV camera frame. A point is seen in a frame if
    it projects inside the image and its camera depth is within
    ``tol`` of that frame's depth at the pixel. Depth maps ``(F, H, W)`` come from ``depths``
    (e.g. the sensor's) or, if None, are rendered from ``mesh`` at most ``max_width`` pixels
    wide (coarser maps suffice for a visibility test and keep ray casting cheap).
    """
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ShapeError(f"cull poses must be (F, 4, 4), got {poses.shape}")
    good = np.isfinite(poses.reshape(len(poses), -1)).all(axis=1)
    if depths is not None:
        depths = np.asarray(depths, dtype=np.float64)
        if depths.shape != (len(poses), intrinsics.height, intrinsics.width):
            raise ShapeError(f"cull depths must be (F, H, W) = ({len(poses)}, "
                             f"{intrinsics.height}, {intrinsics.width}), got {depths.shape}")
        cam = intrinsics
    elif mesh is not None:
        w = min(max_width, intrinsics.width)
        cam = intrinsics.resize(w, max(1, round(intrinsics.height * w / intrinsics.width)))
    else:
        raise ValueError("visible_mask needs depth maps or a mesh to render them from")
    K = cam.matrix_tensor(dtype=torch.float64)
    pts = torch.as_tensor(np.asarray(points, dtype=np.float64))[None]
    seen = np.zeros(len(points), dtype=bool)
    for f in progress_bar(np.flatnonzero(good), desc="cull GT", leave=False):
        T = torch.from_numpy(poses[f])
        D = depths[f] if depths is not None else render_mesh_depth(mesh, poses[f], cam)
        uv, z = world_to_pixels(pts, K, T)
        inside = in_frustum(uv, z, cam.width, cam.height)[0].numpy()
        idx = np.flatnonzero(inside & ~seen)
        if len(idx) == 0:
            continue
        uvi = np.rint(uv[0, idx].numpy()).astype(np.int64)
        u = np.clip(uvi[:, 0], 0, cam.width - 1)
        v = np.clip(uvi[:, 1], 0, cam.height - 1)
        d = D[v, u]
        ok = (d > 0) & (np.abs(z[0, idx].numpy() - d) < tol)
        seen[idx[ok]] = True
    return seen


def mesh_metrics(gt_mesh, rec_mesh, n_points: int = 200_000, threshold: float = 0.05,
                 seed: int = 0, cull_poses=None, intrinsics: Intrinsics | None = None,
                 cull_depths=None, depth_tol: float = 0.05) -> dict:
    """Accuracy / completion (cm) and completion ratio (%) of ``rec_mesh`` against ``gt_mesh``.

    Args:
        gt_mesh, rec_mesh: ``trimesh.Trimesh`` or mesh file paths (world frame, metres).
        n_points: samples per mesh. threshold: completion-ratio distance (m).
        seed: sampling seed (GT uses ``seed``, reconstruction ``seed + 1``).
        cull_poses: optional ``(F, 4, 4)`` camera-to-world poses with ``intrinsics``: only GT
            samples seen by a frame (see :func:`visible_mask`, depths ``cull_depths (F, H, W)``
            or rendered from the GT mesh) count for completion. Accuracy still uses all GT
            samples, so a correct surface the cameras glimpsed at a grazing angle is not
            punished.

    Returns:
        ``dict(accuracy_cm, completion_cm, completion_ratio, n_gt, n_rec)``.
    """
    gt = load_mesh(gt_mesh) if isinstance(gt_mesh, (str, Path)) else check_mesh(gt_mesh, "gt_mesh")
    rec = (load_mesh(rec_mesh) if isinstance(rec_mesh, (str, Path))
           else check_mesh(rec_mesh, "rec_mesh"))
    if int(n_points) < 1:
        raise ValueError(f"n_points must be >= 1, got {n_points}")
    if not threshold > 0:
        raise ValueError(f"threshold must be > 0, got {threshold}")
    p_gt = sample_surface(gt, n_points, seed)
    p_rec = sample_surface(rec, n_points, seed + 1)
    p_gt_comp = p_gt
    if cull_poses is not None:
        if intrinsics is None:
            raise ValueError("culling by cull_poses needs the camera intrinsics")
        seen = visible_mask(p_gt, cull_poses, intrinsics, depths=cull_depths, mesh=gt,
                            tol=depth_tol)
        if not seen.any():
            raise DataError("no GT sample point is visible from the given cameras "
                            "(check the poses' convention and the intrinsics)")
        p_gt_comp = p_gt[seen]
    acc = nearest_distances(p_rec, p_gt)
    comp = nearest_distances(p_gt_comp, p_rec)
    return {
        "accuracy_cm": float(acc.mean() * 100.0),
        "completion_cm": float(comp.mean() * 100.0),
        "completion_ratio": float((comp < threshold).mean() * 100.0),
        "n_gt": int(len(p_gt_comp)),
        "n_rec": int(len(p_rec)),
    }
