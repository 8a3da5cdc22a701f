"""One runner per method type: ``runner(dataset, spec, ctx) -> MethodOutput``.

A runner raises :class:`NotAvailable` when the method cannot be run in this build (the
neural system or an ablation flag not there yet); the suite turns that into a table row.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from neslam.baselines.common import TrackResult, run_tracker, save_result
from neslam.errors import ConfigError


class NotAvailable(Exception):
    """The method (or the part of it a row needs) does not exist in this build."""


@dataclass
class MethodOutput:
    track: TrackResult | None = None
    mesh: tuple | None = None  # (vertices, faces, colors) or a mesh file path
    image_metrics: dict = field(default_factory=dict)  # depth_l1_cm, psnr
    n_frames: int = 0  # frames the method processed (for seconds per frame)


@dataclass
class Context:
    out_dir: Path  # this row's output folder
    tracks: dict  # method name -> TrackResult of earlier rows on the same dataset
    device: str = "cpu"
    seed: int = 0
    progress: bool = True


def build_config(cls, options: dict, where: str):
    """A baseline's config dataclass from a dict, unknown keys named."""
    names = {f.name for f in dataclasses.fields(cls)}
    bad = set(options) - names
    if bad:
        raise ConfigError(f"{where}.{sorted(bad)[0]}", f"unknown option; known: {sorted(names)}")
    cfg = cls(**options)
    if hasattr(cfg, "validate"):
        cfg.validate()
    return cfg


def run_orb(dataset, spec, ctx: Context) -> MethodOutput:
    from neslam.baselines.orb import ORBConfig, ORBOdometry

    cfg = build_config(ORBConfig, {"seed": ctx.seed, **spec.options}, f"{spec.name}.options")
    res = run_tracker(ORBOdometry(cfg), dataset, spec.name, ctx.progress)
    save_result(res, ctx.out_dir)
    return MethodOutput(track=res, n_frames=len(dataset))


def run_odometry(dataset, spec, ctx: Context) -> MethodOutput:
    from neslam.odometry import DenseOdometry, DenseOdometryConfig

    cfg = build_config(DenseOdometryConfig, spec.options, f"{spec.name}.options")
    res = run_tracker(DenseOdometry(cfg), dataset, spec.name, ctx.progress)
    save_result(res, ctx.out_dir)
    return MethodOutput(track=res, n_frames=len(dataset))


def run_colmap_method(dataset, spec, ctx: Context) -> MethodOutput:
    from neslam.baselines.colmap import ColmapConfig, run_colmap

    cfg = build_config(ColmapConfig, {"seed": ctx.seed, **spec.options}, f"{spec.name}.options")
    res = run_colmap(dataset, cfg, spec.name)
    save_result(res, ctx.out_dir)
    return MethodOutput(track=res, n_frames=int(res.extra.get("submitted", 0)))


def align_to_gt(track: TrackResult, dataset) -> np.ndarray:
    """A tracker's poses in the GT world, anchored at the first frame with GT.

    Trackers start at the identity, so their map lives in their own frame. The ATE's
    Umeyama fit uses positions only, which leaves the rotation about a near-straight path
    free, so it cannot place a map; anchoring the first pose on its GT (as SLAM systems
    are initialised) can. Without GT the poses are returned unchanged.
    """
    from neslam.geometry import pose_inverse

    gt = dataset.gt_poses()[track.indices]
    ok = np.flatnonzero(np.isfinite(gt.reshape(len(gt), -1)).all(1))
    if len(ok) == 0:
        return track.poses
    if track.extra.get("align") == "sim3":
        # depth is metric: a scaled (monocular) trajectory would fuse it at the wrong places
        raise NotAvailable("fusing metric depth at a Sim(3)-scaled (monocular) trajectory")
    k = ok[0]
    anchor = gt[k] @ pose_inverse(torch.from_numpy(track.poses[k])).numpy()
    return anchor[None] @ track.poses


def run_tsdf(dataset, spec, ctx: Context) -> MethodOutput:
    from neslam.baselines.tsdf import TSDFConfig, fuse_dataset, write_mesh_ply

    cfg = build_config(TSDFConfig, spec.options, f"{spec.name}.options")
    if spec.poses == "gt":
        poses = dataset.gt_poses()
        if not np.isfinite(poses.reshape(len(poses), -1)).all(1).any():
            raise NotAvailable("dataset has no ground-truth poses to fuse at")
    else:
        src = ctx.tracks.get(spec.poses)
        if src is None or len(src.poses) == 0:
            raise NotAvailable(f"no trajectory from '{spec.poses}' on this dataset")
        poses = np.full((len(dataset), 4, 4), np.nan)
        poses[src.indices] = align_to_gt(src, dataset)
    vol = fuse_dataset(dataset, poses, cfg, progress=ctx.progress)
    v, f, c = vol.mesh()
    write_mesh_ply(ctx.out_dir / "mesh.ply", v, f, c)
    return MethodOutput(mesh=(v, f, c), n_frames=len(dataset))


def run_neslam(dataset, spec, ctx: Context) -> MethodOutput:
    """The neural system as one more row; ``spec.set`` holds ablation overrides."""
    try:
        from neslam.slam import NeSLAM, load_config
    except ImportError as e:
        raise NotAvailable(f"neslam.slam not importable ({e})") from None
    from neslam.slam.cli import default_config_path
    from neslam.slam.system import dataset_kind

    # no config named: the dataset kind's preset, exactly what `neslam run` would use
    path = spec.config or default_config_path(dataset_kind(dataset))
    try:
        cfg = load_config(path, overrides=[*spec.set, f"seed={ctx.seed}"], system=spec.system)
    except ConfigError as e:
        # an ablation flag the system does not have (yet) is a missing part, not a typo here
        raise NotAvailable(str(e)) from None
    summary = NeSLAM(cfg, device=ctx.device).run(dataset, ctx.out_dir, overwrite=True) or {}
    from neslam.data.trajectory import read_tum_trajectory

    traj = ctx.out_dir / "trajectory.txt"
    if not traj.is_file():
        raise RuntimeError(f"NeSLAM wrote no trajectory at {traj}")
    stamps, poses = read_tum_trajectory(traj)
    ts = dataset.timestamps()
    idx = np.array([int(np.argmin(np.abs(ts - s))) for s in stamps])
    failures = summary.get("tracking", {}).get("failed_frames", [])
    lost = np.zeros(len(poses), bool)
    pos = {int(i): k for k, i in enumerate(idx)}
    for item in failures:
        k = pos.get(int(item[0]))
        if k is not None:
            lost[k] = True
    track = TrackResult(spec.name, stamps, poses, lost, np.zeros(len(poses)), idx)
    img = summary.get("image", {}) if isinstance(summary, dict) else {}
    mesh = ctx.out_dir / "mesh.ply"
    return MethodOutput(track=track, mesh=mesh if mesh.is_file() else None,
                        image_metrics={"depth_l1_cm": img.get("depth_l1_cm"),
                                       "psnr": img.get("psnr_db", img.get("psnr"))},
                        n_frames=len(dataset))


RUNNERS = {
    "orb": run_orb,
    "odometry": run_odometry,
    "colmap": run_colmap_method,
    "tsdf": run_tsdf,
    "neslam": run_neslam,
}
