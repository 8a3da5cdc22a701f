"""TSDF fusion of depth maps at given poses, and its mesh (marching cubes).

A compact dense TSDF in torch (OpenCV 5's ``cv2.Volume`` fuses too but only returns points,
not a mesh). Each voxel centre is projected into every depth map with
:func:`neslam.geometry.world_to_pixels`; the signed distance along the ray is truncated,
and averaged with weight 1 per observation (Curless & Levoy).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from neslam.data.frame import RGBDDataset
from neslam.errors import ConfigError, DataError, ShapeError
from neslam.geometry import Intrinsics, depth_to_world_points, in_frustum, world_to_pixels
from neslam.io_utils import atomic_write_bytes
from neslam.logs import progress_bar


@dataclass
class TSDFConfig:
    voxel_size: float = 0.02  # m
    truncation: float = 0.06  # m, about 3 voxels
    max_depth: float = 5.0
    margin: float = 0.1  # m added around the bounds estimated from the depth
    max_voxels: int = 40_000_000  # refuse volumes that would not fit in memory

    def validate(self) -> None:
        if self.voxel_size <= 0:
            raise ConfigError("tsdf.voxel_size", f"must be > 0, got {self.voxel_size}")
        if self.truncation < self.voxel_size:
            raise ConfigError("tsdf.truncation", "must be >= voxel_size")


class TSDFVolume:
    """Dense TSDF over the world box ``bounds (2, 3)`` (metres)."""

    def __init__(self, bounds: np.ndarray, cfg: TSDFConfig | None = None, color: bool = True):
        self.cfg = cfg or TSDFConfig()
        self.cfg.validate()
        bounds = np.asarray(bounds, dtype=np.float64)
        if (bounds.shape != (2, 3) or not np.isfinite(bounds).all()
                or (bounds[1] <= bounds[0]).any()):
            raise ShapeError(f"bounds must be a finite (2, 3) [min, max] box, got {bounds}")
        self.origin = bounds[0]
        self.dims = np.ceil((bounds[1] - bounds[0]) / self.cfg.voxel_size).astype(int) + 1
        n = int(np.prod(self.dims))
        if n > self.cfg.max_voxels:
            raise ConfigError("tsdf.voxel_size", f"{self.dims.tolist()} = {n} voxels exceed "
                              f"max_voxels {self.cfg.max_voxels}; use a larger voxel")
        self.tsdf = torch.ones(n, dtype=torch.float32)
        self.weight = torch.zeros(n, dtype=torch.float32)
        self.rgb = torch.zeros(n, 3, dtype=torch.float32) if color else None
        idx = np.stack(np.meshgrid(*[np.arange(d) for d in self.dims], indexing="ij"), -1)
        self.centres = torch.from_numpy(
            (self.origin + idx.reshape(-1, 3) * self.cfg.voxel_size).astype(np.float32))

    def integrate(self, depth: np.ndarray, intrinsics: Intrinsics, T_wc: np.ndarray,
                  color: np.ndarray | None = None) -> None:
        """Fuse one ``(H, W)`` depth map (metres, 0 = missing) seen from ``T_wc (4, 4)``."""
        H, W = intrinsics.height, intrinsics.width
        if depth.shape != (H, W):
            raise ShapeError(f"depth {depth.shape} does not match intrinsics {(H, W)}")
        if not np.isfinite(T_wc).all():
            raise ShapeError("integrate: pose is not finite")
        K = intrinsics.matrix_tensor()
        uv, z = world_to_pixels(self.centres[None], K, torch.from_numpy(T_wc).float())
        uv, z = uv[0], z[0]
        vis = in_frustum(uv, z, W, H, near=1e-3, far=self.cfg.max_depth + self.cfg.truncation)
        ids = torch.nonzero(vis).squeeze(1)
        ui = uv[ids, 0].round().long().clamp(0, W - 1)
        vi = uv[ids, 1].round().long().clamp(0, H - 1)
        d = torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32))[vi, ui]
        sdf = d - z[ids]
        keep = (d > 0) & (d < self.cfg.max_depth) & (sdf > -self.cfg.truncation)
        ids, sdf = ids[keep], sdf[keep]
        tsdf = (sdf / self.cfg.truncation).clamp(max=1.0)
        w_old = self.weight[ids]
        w_new = w_old + 1.0
        self.tsdf[ids] = (self.tsdf[ids] * w_old + tsdf) / w_new
        if self.rgb is not None and color is not None:
            c = torch.from_numpy(np.ascontiguousarray(color, dtype=np.float32))
            c = c[vi[keep], ui[keep]]
            self.rgb[ids] = (self.rgb[ids] * w_old[:, None] + c) / w_new[:, None]
        self.weight[ids] = w_new

    def mesh(self):
        """Marching cubes on the zero level set: ``(vertices (V, 3), faces (F, 3), colors (V, 3))``.

        Only voxels observed near a surface take part. Unobserved ones would invent surface
        in unseen space; and where a voxel deep behind a surface (tsdf ~ -1) neighbours one
        another view saw as free space (+1), marching cubes would find a phantom sheet one
        truncation behind every wall. A true crossing has both corners within one voxel of
        the surface, i.e. ``|tsdf| <= voxel / truncation``; the band kept is twice that.
        """
        from skimage.measure import marching_cubes

        vol = self.tsdf.reshape(*self.dims).numpy()
        band = min(0.9, 2.0 * self.cfg.voxel_size / self.cfg.truncation)
        observed = (self.weight.reshape(*self.dims).numpy() > 0) & (np.abs(vol) < band)
        if not observed.any() or vol[observed].min() > 0 or vol[observed].max() < 0:
            raise DataError("TSDF volume has no surface (no depth fused, or poses outside it)")
        verts, faces, _, _ = marching_cubes(vol, level=0.0, mask=observed)
        colors = None
        if self.rgb is not None:
            vi = np.clip(np.round(verts).astype(int), 0, self.dims - 1)
            flat = np.ravel_multi_index(vi.T, self.dims)
            colors = self.rgb[torch.from_numpy(flat)].numpy()
        return self.origin + verts * self.cfg.voxel_size, faces, colors


def bounds_from_depth(dataset: RGBDDataset, poses: np.ndarray, cfg: TSDFConfig,
                      step: int = 5, pixel_step: int = 4) -> np.ndarray:
    """World box ``(2, 3)`` holding the back-projected depth of every ``step``-th frame."""
    pts = []
    for i in range(0, len(dataset), step):
        if not np.isfinite(poses[i]).all():
            continue
        f = dataset[i]
        d = f.depth[::pixel_step, ::pixel_step].copy()
        d[d > cfg.max_depth] = 0
        intr = f.intrinsics.resize(d.shape[1], d.shape[0])
        p = depth_to_world_points(torch.from_numpy(d)[None, None], intr.matrix_tensor()[None],
                                  torch.from_numpy(poses[i]).float()[None])[0]
        pts.append(p[torch.from_numpy(d.reshape(-1)) > 0].numpy())
    pts = np.concatenate(pts) if pts else np.zeros((0, 3))
    if len(pts) == 0:
        raise DataError("no valid depth at the given poses to bound the TSDF volume",
                        getattr(dataset, "root", None))
    lo, hi = np.percentile(pts, 0.5, axis=0), np.percentile(pts, 99.5, axis=0)
    return np.stack([lo - cfg.margin, hi + cfg.margin])


def fuse_dataset(dataset: RGBDDataset, poses: np.ndarray, cfg: TSDFConfig | None = None,
                 bounds: np.ndarray | None = None, progress: bool = True) -> TSDFVolume:
    """Fuse every frame of ``dataset`` at ``poses (N, 4, 4)``; non-finite poses are skipped."""
    cfg = cfg or TSDFConfig()
    poses = np.asarray(poses, dtype=np.float64)
    if poses.shape != (len(dataset), 4, 4):
        raise ShapeError(f"need {len(dataset)} poses (N, 4, 4), got {poses.shape}")
    if not np.isfinite(poses.reshape(len(poses), -1)).all(1).any():
        raise DataError("no finite pose to fuse at", getattr(dataset, "root", None))
    if bounds is None:
        bounds = bounds_from_depth(dataset, poses, cfg)
    vol = TSDFVolume(bounds, cfg)
    for i in progress_bar(range(len(dataset)), desc="tsdf", disable=not progress, leave=False):
        if np.isfinite(poses[i]).all():
            f = dataset[i]
            vol.integrate(f.depth, f.intrinsics, poses[i], f.color)
    return vol


def write_mesh_ply(path: str | Path, vertices, faces, colors=None) -> None:
    """Write a PLY mesh atomically."""
    import trimesh

    path = Path(path)
    vc = None if colors is None else np.clip(np.asarray(colors) * 255, 0, 255).astype(np.uint8)
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, vertex_colors=vc, process=False)
    atomic_write_bytes(path, mesh.export(file_type="ply"))
