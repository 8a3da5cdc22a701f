"""Dense pseudo-ground-truth depth for real RGB-D frames: TSDF fusion at known poses.

Real sensors give no clean depth to train the depth network on. Fusing every frame of a
recording at its ground-truth poses (:class:`neslam.baselines.tsdf.TSDFVolume`) averages the
sensor noise over many views and fills a frame's holes with what other views saw; ray-casting
the fused surface back into each frame gives a dense target. It is trusted only where the
fused surface is well observed:

* the voxel at the hit point was observed by at least ``min_weight`` frames;
* where the frame itself measured depth, the fused surface agrees with it within
  ``max_disagreement + rel_disagreement * depth`` (a pose or sync error, a moving object or
  a surface the TSDF smeared would otherwise teach the net to move good readings);
* no depth edge of the fused surface lies within ``edge_radius`` pixels: a pose or
  colour / depth sync error of a pixel or two moves an edge, and which side of it a pixel
  lies on is then a guess.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from neslam.errors import ConfigError, DataError, ShapeError
from neslam.io_utils import atomic_savez
from neslam.logs import progress_bar


@dataclass
class PseudoDepthConfig:
    voxel_size: float = 0.02  # m, TSDF voxel
    truncation: float = 0.06  # m
    max_depth: float = 4.0  # m, readings beyond are neither fused nor targets
    min_weight: int = 5  # frames that observed the voxel at the hit
    max_disagreement: float = 0.03  # m, against the frame's own reading ...
    rel_disagreement: float = 0.02  # ... plus this fraction of its depth
    edge_radius: int = 2  # px kept clear of depth edges of the fused surface ...
    edge_jump: float = 0.05  # m, ... where neighbouring depths differ by more than this

    def validate(self) -> None:
        for name in ("voxel_size", "truncation", "max_depth"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"pseudo_depth.{name}", f"must be > 0, got {getattr(self, name)}")
        if self.min_weight < 1:
            raise ConfigError("pseudo_depth.min_weight", f"must be >= 1, got {self.min_weight}")
        if self.edge_radius < 0 or self.edge_jump <= 0:
            raise ConfigError("pseudo_depth.edge_radius", "needs edge_radius >= 0, edge_jump > 0")
        if self.max_disagreement < 0 or self.rel_disagreement < 0:
            raise ConfigError("pseudo_depth.max_disagreement", "must be >= 0")


def weight_at(vol, points: np.ndarray) -> np.ndarray:
    """Observation count ``(N,)`` of the voxel nearest each world point ``(N, 3)`` (0 outside)."""
    idx = np.round((np.asarray(points) - vol.origin) / vol.cfg.voxel_size).astype(np.int64)
    inside = ((idx >= 0) & (idx < vol.dims)).all(1)
    out = np.zeros(len(idx), np.float32)
    if inside.any():
        flat = np.ravel_multi_index(idx[inside].T, vol.dims)
        out[inside] = vol.weight.numpy()[flat]
    return out


def near_depth_edge(depth: np.ndarray, radius: int, jump: float) -> np.ndarray:
    """``(H, W)`` bool: within ``radius`` px (Chebyshev) of a pixel whose 4-neighbour differs
    from it by more than ``jump``, or of a pixel without depth (0), in ``depth (H, W)``."""
    d = np.asarray(depth, dtype=np.float32)
    hole = ~(d > 0)
    edge = hole.copy()
    dy = np.abs(np.diff(d, axis=0)) > jump
    dx = np.abs(np.diff(d, axis=1)) > jump
    edge[1:] |= dy
    edge[:-1] |= dy
    edge[:, 1:] |= dx
    edge[:, :-1] |= dx
    if radius > 0:
        from scipy import ndimage

        edge = ndimage.binary_dilation(edge, np.ones((2 * radius + 1,) * 2, bool))
    return edge & ~hole


def trusted_mask(pgt: np.ndarray, weight: np.ndarray, raw: np.ndarray,
                 cfg: PseudoDepthConfig) -> np.ndarray:
    """Where the pseudo-GT ``pgt (H, W)`` is a target: hit, well observed, clear of its depth
    edges (:func:`near_depth_edge`) and, where the frame measured ``raw (H, W)``, in
    agreement with it. ``weight (H, W)`` from :func:`weight_at`."""
    if not (pgt.shape == weight.shape == raw.shape):
        raise ShapeError(f"pgt {pgt.shape}, weight {weight.shape}, raw {raw.shape} differ")
    ok = (pgt > 0) & (pgt < cfg.max_depth) & (weight >= cfg.min_weight)
    measured = np.isfinite(raw) & (raw > 0)
    tol = cfg.max_disagreement + cfg.rel_disagreement * pgt
    ok &= ~measured | (np.abs(np.where(measured, raw, 0.0) - pgt) <= tol)
    return ok & ~near_depth_edge(pgt, cfg.edge_radius, cfg.edge_jump)


def pseudo_gt_depth(dataset, poses: np.ndarray | None = None,
                    cfg: PseudoDepthConfig | None = None, progress: bool = True) -> dict:
    """Pseudo-GT of every frame of ``dataset`` at ``poses (N, 4, 4)`` (default its GT).

    Returns ``color (N, H, W, 3)`` float16, ``raw (N, H, W)`` the sensor depth, ``depth (N, H,
    W)`` the fused surface's depth (0 = no hit) and ``valid (N, H, W)`` bool (:func:`trusted_mask`),
    all at the dataset's resolution. Frames without a finite pose get ``valid`` all False.
    """
    import trimesh

    from neslam.baselines.tsdf import TSDFConfig, fuse_dataset
    from neslam.geometry.raycast import cast_mesh, make_intersector

    cfg = cfg or PseudoDepthConfig()
    cfg.validate()
    poses = dataset.gt_poses() if poses is None else np.asarray(poses, dtype=np.float64)
    if poses.shape != (len(dataset), 4, 4):
        raise ShapeError(f"need {len(dataset)} poses (N, 4, 4), got {poses.shape}")
    finite = np.isfinite(poses.reshape(len(poses), -1)).all(1)
    if not finite.any():
        raise DataError("no ground-truth pose to fuse the pseudo-GT depth at",
                        getattr(dataset, "root", None))
    tcfg = TSDFConfig(voxel_size=cfg.voxel_size, truncation=cfg.truncation,
                      max_depth=cfg.max_depth)
    vol = fuse_dataset(dataset, poses, tcfg, progress=progress)
    v, f, _ = vol.mesh()
    mesh = trimesh.Trimesh(v, f, process=False)
    hit_test, _ = make_intersector(mesh)
    intr = dataset.intrinsics
    n, H, W = len(dataset), intr.height, intr.width
    out = {"color": np.zeros((n, H, W, 3), np.float16), "raw": np.zeros((n, H, W), np.float32),
           "depth": np.zeros((n, H, W), np.float32), "valid": np.zeros((n, H, W), bool)}
    for i in progress_bar(range(n), desc="pseudo-GT depth", disable=not progress, leave=False):
        fr = dataset[i]
        out["color"][i], out["raw"][i] = fr.color, fr.depth
        if not finite[i]:
            continue
        hit = cast_mesh(mesh, poses[i], fr.intrinsics, hit_test)
        w = weight_at(vol, hit["points"].reshape(-1, 3)).reshape(H, W)
        out["depth"][i] = hit["depth"]
        out["valid"][i] = trusted_mask(hit["depth"], w, fr.depth, cfg)
    return out


def target_depth(pgt: dict) -> np.ndarray:
    """The training / scoring target ``(N, H, W)`` float32 of a :func:`pseudo_gt_depth`
    result: the fused depth where trusted, 0 elsewhere."""
    return np.where(pgt["valid"], pgt["depth"], 0.0).astype(np.float32)


def load_or_make(data_dir: str | Path, cache_dir: str | Path, resolution=(320, 240),
                 cfg: PseudoDepthConfig | None = None, progress: bool = True) -> dict:
    """:func:`pseudo_gt_depth` of the recording at ``data_dir``, cached as one ``.npz``."""
    from neslam.data import open_dataset

    data_dir = Path(data_dir)
    cache = Path(cache_dir) / f"pgt_{data_dir.name}_{resolution[0]}x{resolution[1]}.npz"
    if cache.is_file():
        try:
            with np.load(cache) as z:
                return {k: z[k] for k in ("color", "raw", "depth", "valid")}
        except (OSError, KeyError, ValueError) as e:
            raise DataError(f"corrupt pseudo-GT cache ({e}); delete it to rebuild", cache) from None
    out = pseudo_gt_depth(open_dataset(data_dir, resolution=resolution), cfg=cfg,
                          progress=progress)
    atomic_savez(cache, **out)
    return out
