"""Run methods x datasets and score every row: the table beside the classical methods.

The machine is shared and noisy, so each row's time is also given as a ratio to a
reference method run in the same invocation on the same dataset, and absolute times come
with their spread (per-frame std, and across repeats when ``repeats > 1``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import threading
import time
import traceback
from pathlib import Path

import numpy as np

from neslam.bench.config import BenchConfig, DatasetSpec, resolve_path
from neslam.bench.distributed import (
    assemble,
    payload,
    plan_runs,
    progress_line,
    run_dir,
    several_seeds,
)
from neslam.bench.methods import RUNNERS, Context, MethodOutput, NotAvailable
from neslam.errors import DataError, NeslamError


class PeakRSS:
    """Peak resident memory (MB) of this process while the block runs, sampled every 10 ms.

    ``getrusage`` only gives the process-lifetime peak, which after the first big method
    says nothing about the later ones.
    """

    def __init__(self, interval: float = 0.01):
        self.interval = interval
        self.peak = 0.0
        self.start = 0.0
        self._stop = threading.Event()

    @staticmethod
    def current_mb() -> float:
        try:
            with open("/proc/self/statm") as f:
                return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
        except OSError:  # no procfs: lifetime peak is the best there is
            import resource

            return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0

    def _run(self) -> None:
        while not self._stop.wait(self.interval):
            self.peak = max(self.peak, self.current_mb())

    def __enter__(self):
        self.start = self.peak = self.current_mb()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, self.current_mb())


# --- datasets -------------------------------------------------------------------------------
def synth_folder(spec: DatasetSpec, cache: Path) -> Path:
    """Generate (once) the synthetic scene of ``spec`` into the cache; its folder."""
    from neslam.data.synth import generate

    params = {"frames": 100, "width": 320, "height": 240, "seed": 0, "noise": "default",
              "scene": "room", "noise_scale": 1.0, **spec.synth}
    key = hashlib.sha1(json.dumps(params, sort_keys=True).encode()).hexdigest()[:10]
    folder = cache / f"{spec.name}_{key}"
    if not (folder / "groundtruth.txt").is_file():
        generate(folder, n_frames=params["frames"], width=params["width"],
                 height=params["height"], seed=params["seed"], noise=params["noise"],
                 scene=params["scene"], noise_scale=params["noise_scale"], overwrite=True)
    return folder


def locate_datasets(cfg: BenchConfig) -> list[tuple[DatasetSpec, Path | None, str | None]]:
    """``(spec, folder or None for synthetic, skip reason)``; a missing required folder raises
    before anything is written."""
    out = []
    for i, spec in enumerate(cfg.datasets):
        if spec.path is None:
            out.append((spec, None, None))
            continue
        folder = resolve_path(spec.path)
        if not folder.is_dir():
            if spec.optional:
                out.append((spec, folder, f"dataset folder not found: {folder}"))
                continue
            raise DataError(f"dataset folder of datasets[{i}] ('{spec.name}') not found", folder)
        out.append((spec, folder, None))
    return out


def open_spec(spec: DatasetSpec, folder: Path | None, cache: Path):
    from neslam.data import open_dataset

    if folder is None:
        folder = synth_folder(spec, cache)
    return open_dataset(folder, resolution=spec.resolution, stride=spec.stride,
                        max_frames=spec.max_frames), folder


# --- scoring --------------------------------------------------------------------------------
def score_track(row: dict, series: dict, track, dataset, cfg: BenchConfig) -> None:
    from neslam.eval.trajectory import align_trajectory, associate, evaluate_trajectory

    align = track.extra.get("align", "se3")
    gt = dataset.gt_poses()
    stamps = dataset.timestamps()
    row["frames_lost"] = track.frames_lost
    if len(track.poses) < 3 or not np.isfinite(gt.reshape(len(gt), -1)).all(1).any():
        return
    # RPE over rpe_delta *frames*: a subsampled method (COLMAP) has fewer poses per frame
    step = max(1, int(np.median(np.diff(track.indices)))) if len(track.indices) > 1 else 1
    delta = max(1, min(round(cfg.rpe_delta / step), len(track.poses) // 3))
    ev = evaluate_trajectory(stamps, gt, track.timestamps, track.poses, align=align,
                             rpe_delta=delta * step)
    row.update(ate_rmse_cm=ev["ate"]["rmse"] * 100, ate_mean_cm=ev["ate"]["mean"] * 100,
               ate_median_cm=ev["ate"]["median"] * 100, align=align,
               static_ate_cm=ev["static_ate"] * 100, nothing_tracked=ev["nothing_tracked"])
    if ev["rpe"] is not None:
        row.update(rpe_trans_cm=ev["rpe"]["trans_rmse"] * 100, rpe_rot_deg=ev["rpe"]["rot_rmse"],
                   rpe_delta=delta * step)
    keep = np.isfinite(gt.reshape(len(gt), -1)).all(1)
    i_gt, i_est = associate(stamps[keep], track.timestamps)
    gt_m, est_m = gt[keep][i_gt], track.poses[i_est]
    aligned, _ = align_trajectory(gt_m, est_m, align)
    series.update(t=(stamps[keep][i_gt] - stamps[0]).tolist(),
                  gt_xyz=gt_m[:, :3, 3].tolist(), est_xyz=aligned[:, :3, 3].tolist(),
                  ate_err_cm=(np.linalg.norm(aligned[:, :3, 3] - gt_m[:, :3, 3], axis=1)
                              * 100).tolist())


def score_mesh(row: dict, mesh, folder: Path, dataset, cfg: BenchConfig) -> None:
    import trimesh

    from neslam.eval.reconstruction import mesh_metrics

    gt_mesh = folder / "mesh.ply"
    if not gt_mesh.is_file():
        row["notes"].append("no GT mesh: Acc/Comp not defined")
        return
    if not isinstance(mesh, (str, Path)):
        v, f, _ = mesh
        mesh = trimesh.Trimesh(vertices=v, faces=f, process=False)
    gt = dataset.gt_poses()
    ok = np.isfinite(gt.reshape(len(gt), -1)).all(1)
    cull = gt[ok][:: max(1, ok.sum() // 20)]  # ~20 views are enough to tell seen from unseen
    m = mesh_metrics(gt_mesh, mesh, n_points=cfg.mesh_points, threshold=cfg.mesh_threshold,
                     seed=cfg.seed, cull_poses=cull, intrinsics=dataset.intrinsics)
    row.update(acc_cm=m["accuracy_cm"], comp_cm=m["completion_cm"],
               comp_ratio=m["completion_ratio"])


# --- the run --------------------------------------------------------------------------------
def run_row(spec, dataset, folder: Path, cfg: BenchConfig, out_dir: Path, tracks: dict,
            progress: bool) -> tuple[dict, dict]:
    row = {"dataset": None, "method": spec.name, "type": spec.type, "status": "ok",
           "notes": [], "n_frames": len(dataset)}
    series: dict = {}
    ctx = Context(out_dir=out_dir, tracks=tracks, device=cfg.device, seed=cfg.seed,
                  progress=progress)
    out_dir.mkdir(parents=True, exist_ok=True)
    times, result = [], None
    try:
        for _ in range(spec.repeats or cfg.repeats):
            with PeakRSS() as mem:
                t0 = time.perf_counter()
                res: MethodOutput = RUNNERS[spec.type](dataset, spec, ctx)
                times.append(time.perf_counter() - t0)
            result = result or res
            row["peak_rss_mb"] = max(row.get("peak_rss_mb", 0.0), mem.peak)
            row["rss_increase_mb"] = max(row.get("rss_increase_mb", 0.0), mem.peak - mem.start)
    except NotAvailable as e:
        row["status"] = f"not available: {e}"
        return row, series
    except Exception as e:  # one broken row must not sink the table
        row["status"] = f"failed: {type(e).__name__}: {e}"
        row["traceback"] = traceback.format_exc(limit=4)
        return row, series
    n = max(result.n_frames, 1)
    row.update(time_total_s=float(np.mean(times)), time_total_std_s=float(np.std(times)),
               repeats=len(times), s_per_frame=float(np.mean(times)) / n)
    tr = result.track
    if tr is not None:
        per_frame = tr.frame_times[tr.frame_times > 0]
        if len(per_frame) > 1 and spec.type in ("orb", "odometry"):
            # tracking alone, without image loading: the spread of the per-frame cost
            row["track_s_per_frame"] = float(np.mean(per_frame))
            row["track_s_per_frame_std"] = float(np.std(per_frame))
        extra = tr.extra
        if "registration_rate" in extra:
            row.update(registration_rate=extra["registration_rate"],
                       registered=extra.get("registered"), submitted=extra.get("submitted"))
        if extra.get("failed"):
            row["status"] = f"failed: {extra['failed']}"
        else:
            tracks[spec.name] = tr
            try:
                score_track(row, series, tr, dataset, cfg)
            except NeslamError as e:
                row["notes"].append(f"trajectory not scored: {e}")
    if result.mesh is not None:
        try:
            score_mesh(row, result.mesh, folder, dataset, cfg)
        except (NeslamError, ValueError) as e:
            row["notes"].append(f"mesh not scored: {e}")
    for k, v in result.image_metrics.items():
        if v is not None:
            row[k] = v
    return row, series


def run_suite(cfg: BenchConfig, out_dir: str | Path, progress: bool = True,
              only_datasets=None, only_methods=None) -> dict:
    """Run every (dataset, seed, method) in this process; returns ``dict(rows, series, meta)``.

    The runs are :func:`plan_runs`' and the result is :func:`assemble`'s, as on the Dask
    path, so both give the same rows in the same order. A dataset is opened once for all
    its seeds; only the current (dataset, seed)'s trajectories are kept, for ``tsdf`` rows.
    """
    out_dir = Path(out_dir)
    check_methods(cfg)  # a bad option or folder raises here, before anything is written
    located = locate_datasets(cfg)
    cache = resolve_path(cfg.cache) if not Path(cfg.cache).is_absolute() else Path(cfg.cache)
    runs, skipped = plan_runs(cfg, located, only_datasets, only_methods)
    several = several_seeds(cfg)
    t_start = time.time()
    payloads: dict = {}
    opened = tracks = None
    opened_name = tracks_key = None
    for run in runs:
        if run.dataset.name != opened_name:  # runs come grouped by dataset
            folder = None if run.folder is None else Path(run.folder)
            opened, opened_name = open_spec(run.dataset, folder, cache), run.dataset.name
        if (run.dataset.name, run.seed) != tracks_key:
            tracks, tracks_key = {}, (run.dataset.name, run.seed)
        dataset, folder = opened
        row, s = run_row(run.method, dataset, folder, dataclasses.replace(cfg, seed=run.seed),
                         run_dir(out_dir, run, several), tracks, progress)
        payloads[run.key] = payload(row, s)
        if progress:
            print(progress_line(run, row["status"], several), flush=True)
    return assemble(cfg, runs, skipped, payloads, t_start)


def check_methods(cfg: BenchConfig) -> None:
    """Build every baseline's config once so a bad option fails before the first run."""
    from neslam.baselines.colmap import ColmapConfig
    from neslam.baselines.orb import ORBConfig
    from neslam.baselines.tsdf import TSDFConfig
    from neslam.bench.methods import build_config
    from neslam.odometry import DenseOdometryConfig

    classes = {"orb": ORBConfig, "odometry": DenseOdometryConfig, "colmap": ColmapConfig,
               "tsdf": TSDFConfig}
    for i, m in enumerate(cfg.methods):
        if m.type in classes:
            build_config(classes[m.type], m.options, f"methods[{i}].options")


def add_time_ratios(rows: list[dict], reference: str) -> None:
    ref = next((r for r in rows if r["method"] == reference and "s_per_frame" in r), None)
    for r in rows:
        if ref is not None and "s_per_frame" in r and ref["s_per_frame"] > 0:
            r["time_ratio"] = r["s_per_frame"] / ref["s_per_frame"]
