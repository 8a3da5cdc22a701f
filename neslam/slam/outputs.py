"""The run folder and the metrics written into it.

Layout of ``OUT``::

    run.json           the folder's status (running / finished / failed / interrupted), the
                       frames done, the command, the dataset, the last checkpoint
    config.yaml        the configuration actually used
    checkpoint.pt      the state of the run for ``--resume``, ``neslam render``, ``neslam mesh``
                       (see neslam.slam.checkpoint)
    trajectory.txt     TUM format: one line appended (and flushed) per tracked frame, rewritten
                       (atomically) with bundle adjustment's refinements at the end
    mesh.ply           marching-cubes mesh with vertex colours, culled to seen space and
                       free of floaters (see neslam.slam.mesh)
    mesh_views/        view_XX.png: the mesh from an overview and a few camera poses
    renders/           frame_XXXXX_{color,depth,std}.png: the map rendered without any depth
                       prior at a few frames (every output.render_step-th pixel)
    priors/            XXXXXX_{depth,std,depth16}.png: the depth prior (D, S) mapping used
                       at as many keyframes (raw depth + sensor S, or the completion net's)
    metrics.json       when ground truth exists (see :func:`compute_metrics`)
    report.html        one offline page of all of it (neslam.slam.report); plots/ its PNGs
    log.txt            the command, machine, package versions and config, then every note
                       (tracking failures, skipped frames) and warning of the run
    keypoint_net_refined.pt   keypoint mode: the detector after online refinement

Every file but the growing trajectory.txt is written to a temporary name first and moved into
place, so a crash never leaves a half-written output; run.json says whether the folder is
complete.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import shutil
import time
from pathlib import Path

import cv2
import numpy as np

from neslam.data.trajectory import TUM_HEADER, tum_lines, write_tum_trajectory
from neslam.errors import OutputError
from neslam.io_utils import atomic_write_bytes, atomic_write_text
from neslam.slam.threads import thread_count, thread_map
from neslam.viz import colorize, encode_png

log = logging.getLogger("neslam.slam")


def _json_safe(x):
    """Plain JSON types; non-finite floats become null (JSON has no NaN)."""
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


RUN_FILE = "run.json"  # the folder's status: running / finished / failed / interrupted


def prepare_folder(root: str | Path, overwrite: bool = False, resume: bool = False) -> Path:
    """Check (and with ``overwrite`` clear) a run folder before anything is written to it.

    A non-empty folder is refused unless ``overwrite`` (only a neslam run folder is cleared,
    never another folder) or ``resume``; a path that is a file, or a folder that cannot be
    made or written, is refused with the reason.
    """
    root = Path(root)
    if root.exists() and not root.is_dir():
        raise OutputError("is a file, not a run folder", root)
    if resume:
        if not (root / RUN_FILE).is_file():
            raise OutputError(f"no {RUN_FILE}: not a neslam run folder to resume", root)
    elif root.is_dir() and any(root.iterdir()):
        if not overwrite:
            raise OutputError("run folder is not empty (an earlier run?); pass --overwrite to "
                              "clear it or --resume to continue it", root)
        if not ((root / RUN_FILE).is_file() or (root / "config.yaml").is_file()):
            raise OutputError(f"not a neslam run folder (no {RUN_FILE}); refusing to clear it",
                              root)
        for p in root.iterdir():
            shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
    try:
        root.mkdir(parents=True, exist_ok=True)
        probe = root / ".write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise OutputError(f"cannot write the run folder ({e.strerror or e})", root) from None
    return root


class RunFolder:
    """Writer of one run's outputs (see the module docstring); ``root`` must have passed
    :func:`prepare_folder`."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.renders = self.root / "renders"
        self.priors = self.root / "priors"  # the depth prior (D, S) of some keyframes
        self._traj = None  # trajectory.txt open for appending during the frame loop

    @property
    def run_path(self) -> Path:
        return self.root / RUN_FILE

    def read_status(self) -> dict:
        """``run.json`` (empty if there is none)."""
        try:
            return json.loads(self.run_path.read_text())
        except FileNotFoundError:
            return {}
        except (OSError, ValueError) as e:
            raise OutputError(f"unreadable {RUN_FILE} ({e})", self.root) from None

    def write_status(self, **fields) -> dict:
        """Update ``run.json`` with ``fields`` (atomically) and return it."""
        info = {**self.read_status(), **fields, "updated": time.strftime("%Y-%m-%dT%H:%M:%S")}
        atomic_write_text(self.run_path, json.dumps(_json_safe(info), indent=2) + "\n")
        return info

    def begin_trajectory(self, stamps, poses) -> None:
        """Rewrite trajectory.txt with the poses so far and keep it open for
        :meth:`append_pose` (one line per tracked frame, flushed)."""
        self.close_trajectory()
        if len(stamps):
            self.write_trajectory(stamps, poses)
        else:
            atomic_write_text(self.trajectory_path, TUM_HEADER)
        self._traj = open(self.trajectory_path, "a", encoding="utf-8")

    def append_pose(self, stamp: float, pose) -> None:
        """One frame's pose, appended and flushed: a killed run keeps every tracked frame
        (as tracked; the final rewrite has bundle adjustment's refinements)."""
        if self._traj is None:
            return
        self._traj.write(tum_lines([stamp], np.asarray(pose)[None], self.trajectory_path)[0])
        self._traj.flush()

    def close_trajectory(self) -> None:
        if self._traj is not None:
            self._traj.close()
            self._traj = None

    @property
    def trajectory_path(self) -> Path:
        return self.root / "trajectory.txt"

    @property
    def mesh_path(self) -> Path:
        return self.root / "mesh.ply"

    @property
    def metrics_path(self) -> Path:
        return self.root / "metrics.json"

    def write_config(self, cfg) -> None:
        from neslam.slam.config import save_config

        save_config(cfg, self.root / "config.yaml")

    def write_trajectory(self, stamps, poses) -> None:
        if len(stamps):
            self.close_trajectory()
            write_tum_trajectory(self.trajectory_path, stamps, poses)

    def write_mesh(self, mesh) -> None:
        atomic_write_bytes(self.mesh_path, mesh.export(file_type="ply"))

    def write_mesh_views(self, mesh, poses: list, intrinsics) -> list[Path]:
        """PNG pictures of ``mesh`` from camera-to-world ``poses`` -> ``mesh_views/``."""
        from neslam.geometry import cast_mesh, make_intersector
        from neslam.viz import shade_mesh_view

        ray, _ = make_intersector(mesh)
        paths = []
        for k, T in enumerate(poses):
            img = shade_mesh_view(mesh, cast_mesh(mesh, T, intrinsics, ray))
            p = self.root / "mesh_views" / f"view_{k:02d}.png"
            atomic_write_bytes(p, encode_png(img))
            paths.append(p)
        return paths

    def write_render(self, index: int, color: np.ndarray, depth: np.ndarray, std: np.ndarray,
                     max_depth: float, stem: str | None = None) -> list[Path]:
        """Colour ``(H, W, 3)`` RGB [0, 1], depth and std ``(H, W)`` metres -> three PNGs
        ``renders/frame_<index>_*.png`` (``<root>/<stem>_*.png`` with a ``stem``)."""
        stem = self.renders / f"frame_{index:05d}" if stem is None else self.root / stem
        rgb = (np.clip(color, 0, 1) * 255 + 0.5).astype(np.uint8)[..., ::-1]
        valid = np.isfinite(depth) & (depth > 0)
        std_max = float(np.percentile(std[valid], 95)) if valid.any() else 1.0
        images = {
            "color": rgb,
            "depth": colorize(depth, 0.0, max_depth, valid),
            "std": colorize(std, 0.0, max(std_max, 1e-3), valid, cv2.COLORMAP_INFERNO),
        }
        paths = []
        for kind, img in images.items():
            p = Path(f"{stem}_{kind}.png")
            atomic_write_bytes(p, encode_png(np.ascontiguousarray(img)))
            paths.append(p)
        return paths

    def write_prior(self, index: int, depth: np.ndarray, std: np.ndarray,
                    max_depth: float) -> tuple:
        """The depth prior (D, S) ``(H, W)`` metres of a frame -> ``priors/``: colour-mapped
        D and S, and D as a 16-bit TUM-scale PNG (value / 5000 = metres, 0 = none)."""
        from neslam.nets.depth_prior import write_prior_images

        return write_prior_images(self.priors, index, depth, std, max_depth, depth16=True)

    def write_metrics(self, metrics: dict) -> None:
        atomic_write_text(self.metrics_path, json.dumps(_json_safe(metrics), indent=2) + "\n")

    @property
    def log_path(self) -> Path:
        return self.root / "log.txt"


# --- metrics -------------------------------------------------------------------------------
def trajectory_metrics(gt_stamps, gt_poses, est_stamps, est_poses, rpe_delta: int = 30) -> dict:
    """ATE (SE(3)-aligned), RPE over ``rpe_delta`` frames and the static-camera score."""
    from neslam.eval.trajectory import evaluate_trajectory

    res = evaluate_trajectory(gt_stamps, gt_poses, est_stamps, est_poses, align="se3",
                              rpe_delta=rpe_delta, rpe_unit="frames", rpe_all_pairs=True)
    out = {
        "ate_rmse_cm": res["ate"]["rmse"] * 100.0,
        "ate": res["ate"],
        "static_ate_cm": res["static_ate"] * 100.0,
        "n_matched": res["n_matched"],
        "nothing_tracked": res["nothing_tracked"],
    }
    # the Sim(3) fit's scale shows a scale drift the SE(3) ATE hides inside its error: < 1
    # means the estimate spreads farther than the camera did. Noise alone also pulls it below
    # 1 when the camera barely moves (tum_fr1_rpy_200: 0.65, GT position std 3.4 cm at most)
    sim = evaluate_trajectory(gt_stamps, gt_poses, est_stamps, est_poses, align="sim3",
                              rpe_delta=rpe_delta, rpe_unit="frames")
    out["ate_sim3_cm"] = sim["ate"]["rmse"] * 100.0
    out["sim3_scale"] = sim["scale"]
    if res["rpe"] is not None:
        out[f"rpe{rpe_delta}_trans_rmse_cm"] = res["rpe"]["trans_rmse"] * 100.0
        out[f"rpe{rpe_delta}_rot_rmse_deg"] = res["rpe"]["rot_rmse"]
        out["rpe"] = res["rpe"]
        # evo's RPE-30 takes pairs (0, 30), (30, 60), ...: six on a 200-frame sequence, so one
        # seed moves it by +-0.15 deg; every pair 30 frames apart is the steadier figure
        every = res["rpe_all_pairs"]
        out[f"rpe{rpe_delta}_all_pairs_trans_rmse_cm"] = every["trans_rmse"] * 100.0
        out[f"rpe{rpe_delta}_all_pairs_rot_rmse_deg"] = every["rot_rmse"]
    return out


def image_metrics(renders: list[dict]) -> dict:
    """Depth L1 (cm) and PSNR (dB) averaged over rendered frames.

    Each item: ``color``, ``depth`` (rendered) and ``ref_color``, ``ref_depth`` (clean
    depth for synthetic scenes, raw sensor depth otherwise).
    """
    from neslam.eval.image import depth_l1_cm, psnr

    l1, ps = [], []
    for r in renders:
        if (r["ref_depth"] > 0).any():
            l1.append(depth_l1_cm(r["depth"], r["ref_depth"]))
        ps.append(psnr(np.clip(r["color"], 0, 1), r["ref_color"]))
    out = {"n_frames": len(renders)}
    if l1:
        out["depth_l1_cm"] = float(np.mean(l1))
    if ps:
        out["psnr_db"] = float(np.mean(ps))
    return out


def reconstruction_metrics(gt_mesh_path, mesh, poses, intrinsics, seed: int = 0) -> dict:
    """Acc / Comp (cm) / Comp-ratio (%, < 5 cm) of ``mesh`` against the GT mesh, completion
    counted on the GT surface the cameras of ``poses (F, 4, 4)`` saw."""
    from neslam.eval.reconstruction import mesh_metrics

    return mesh_metrics(gt_mesh_path, mesh, n_points=100_000, threshold=0.05, seed=seed,
                        cull_poses=poses, intrinsics=intrinsics)


# --- end of a run ----------------------------------------------------------------------------
def peak_rss_mb() -> float:
    """This process's peak resident memory so far, MiB (Linux reports KiB)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def process_seconds() -> float | None:
    """Seconds since this process started (Linux ``/proc``; None elsewhere): its imports and
    start-up included, which no timer inside the run can see."""
    try:
        with open("/proc/self/stat") as f:
            after_name = f.read().rsplit(")", 1)[1].split()
        with open("/proc/uptime") as f:
            uptime = float(f.read().split()[0])
        # field 22 of stat, starttime in clock ticks after boot (the 20th after the name)
        return uptime - int(after_name[19]) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def render_indices(indices: list[int], keyframe_indices: set[int], n: int) -> list[int]:
    """Up to ``n`` frame indices spread over the run, preferring frames mapping never used."""
    if n <= 0 or not indices:
        return []
    held = [i for i in indices if i not in keyframe_indices] or list(indices)
    pos = np.linspace(0, len(held) - 1, min(n, len(held))).round().astype(int)
    return sorted({held[p] for p in pos})


@contextlib.contextmanager
def _timed(parts: dict, name: str):
    t = time.perf_counter()
    try:
        yield
    finally:
        parts[name] = time.perf_counter() - t


def frame_intrinsics(dataset):
    """The intrinsics of the dataset's frames (of the first frame when it has none itself)."""
    intr = getattr(dataset, "intrinsics", None)
    return intr if intr is not None else dataset[0].intrinsics


def map_metrics(rec, dataset, mesh) -> dict:
    """The honest map figures (:mod:`neslam.slam.map_eval`) at ``output.eval_views`` poses
    spread over the run."""
    from neslam.slam.map_eval import MapEvaluator, eval_indices

    cfg, st = rec.cfg, rec.state
    o, r = cfg.output, cfg.render
    pos_of = {idx: k for k, idx in enumerate(st.indices)}
    ev = MapEvaluator(rec.field, mesh, r.near, r.far, o.eval_step, o.eval_strat,
                      o.eval_surface, o.eval_passes, o.render_chunk)
    views = eval_indices(st.indices, o.eval_views)
    clean = True  # every evaluated frame has clean (synthetic) depth
    held_poses, held_depths = [], []
    kf_idx = {kf.index for kf in st.keyframes}

    def render(i):  # in a worker thread: the field's renders are the finish's costly part
        frame = dataset[i]
        T = st.poses[pos_of[i]].numpy()
        return frame, T, ev.render(T, frame.intrinsics)

    # views render side by side and are scored in order: the same figures as one by one
    for i, (frame, T, rendered) in zip(views, thread_map(render, views, o.threads)):
        has_clean = frame.depth_clean is not None
        clean &= has_clean
        ref = frame.depth_clean if has_clean else frame.depth
        ev.view(i, T, frame.intrinsics, frame.color, ref, rendered, frame.image_mask)
        if i not in kf_idx:
            held_poses.append(T)
            held_depths.append(np.nan_to_num(np.asarray(frame.depth, dtype=np.float32)))
    res = ev.summary()
    res["keyframe_views"] = sum(v in kf_idx for v in res["views"])
    res["reference_depth"] = "clean" if clean else "sensor"
    if len(mesh.faces) and held_poses:
        from neslam.eval.floaters import floater_share

        res["floaters_heldout_pct"] = floater_share(
            mesh, np.stack(held_poses), np.stack(held_depths), frame_intrinsics(dataset),
            o.floater_tol, seed=cfg.seed)
    return res


def render_unguided(field, T_wc, intrinsics, cfg) -> dict:
    """The map alone seen from ``T_wc (4, 4)`` with a run's settings: colour ``(H, W, 3)``,
    depth and uncertainty ``(H, W)`` (tensors), coarse-to-fine without any depth prior
    (``output.eval_passes`` passes of ``output.render_strat + render_surface`` samples)."""
    import torch

    from neslam.render import render_image

    r, o = cfg.render, cfg.output
    return render_image(field, torch.as_tensor(T_wc).float(), intrinsics, r.near, r.far,
                        chunk=o.render_chunk, n_strat=o.render_strat,
                        n_surface=o.render_surface, prior_passes=o.eval_passes)


def render_frames(rec, out, dataset) -> dict:
    """``output.n_renders`` frames each: the map rendered alone into ``renders/`` at frames
    mapping never used (every ``output.render_step``-th pixel), and at keyframes their
    depth prior into ``priors/`` with the ``*_guided`` figures of renders whose samples follow
    that prior (every ``output.eval_step``-th pixel; how well the map fits the depth it was
    given, not a map figure). The priors are the ones mapping used (:meth:`RunRecord.priors`),
    not computed again."""
    import torch

    from neslam.render import render_image

    cfg, st = rec.cfg, rec.state
    o, r = cfg.output, cfg.render
    priors = rec.priors()
    frames = render_indices(st.indices, set(priors), o.n_renders)
    guided = render_indices(sorted(priors), set(), o.n_renders)
    s = o.eval_step
    c = s // 2

    def render(i):  # in a worker thread
        frame = dataset[i]
        T = torch.as_tensor(rec.pose_of(i)).float()
        return frame, render_unguided(rec.field, T, frame.intrinsics.subsample(o.render_step),
                                      cfg)

    def render_guided(i):
        frame = dataset[i]
        D, S = (v.float() for v in priors[i])
        T = torch.as_tensor(rec.pose_of(i)).float()
        g = render_image(rec.field, T, frame.intrinsics.subsample(s), r.near, r.far,
                         chunk=o.render_chunk, prior_depth=D[c::s, c::s],
                         prior_std=torch.clamp(S[c::s, c::s], min=r.surface_std_min),
                         n_strat=o.render_strat, n_surface=o.render_surface)
        return frame, D, S, g

    for i, (_, img) in zip(frames, thread_map(render, frames, o.threads)):
        out.write_render(i, *(img[k].cpu().numpy() for k in ("color", "depth", "std")),
                         max_depth=r.far)
    renders = []
    for i, (frame, D, S, g) in zip(guided, thread_map(render_guided, guided, o.threads)):
        out.write_prior(i, D.cpu().numpy(), S.cpu().numpy(), max_depth=r.far)
        ref = frame.depth_clean if frame.depth_clean is not None else frame.depth
        renders.append({"color": g["color"].cpu().numpy(), "depth": g["depth"].cpu().numpy(),
                        "ref_color": frame.color[c::s, c::s],
                        "ref_depth": np.nan_to_num(ref)[c::s, c::s]})
    if not renders:
        return {}
    m = image_metrics(renders)
    res = {"guided_frames": guided}
    if "depth_l1_cm" in m:
        res["depth_l1_guided_cm"] = m["depth_l1_cm"]
    if "psnr_db" in m:
        res["psnr_guided_db"] = m["psnr_db"]
    return res


def mesh_view_poses(poses: list, mesh, n: int) -> list[np.ndarray]:
    """``n`` viewpoints of a mesh: an overview from above and behind the first camera, and
    camera poses spread over the run, each pulled 0.5 m back along its view axis."""
    from neslam.geometry import look_at

    if n <= 0 or not poses:
        return []
    views = []
    centre = np.asarray(mesh.bounds).mean(0)
    first = np.asarray(poses[0])
    # "up" of the first camera (its -y axis) keeps the overview upright in any world frame
    up = -first[:3, 1]
    eye = first[:3, 3] - 1.0 * first[:3, 2] + 1.5 * up
    try:
        views.append(look_at(eye, centre, up=up))
    except ValueError:
        pass
    for k in np.linspace(0, len(poses) - 1, max(n - len(views), 0)).round().astype(int):
        T = np.array(poses[k], dtype=np.float64)
        T[:3, 3] -= 0.5 * T[:3, 2]
        views.append(T)
    return views[:n]


def _run_record(rec, dataset, status: str) -> dict:
    """What every metrics.json holds, finished or not: status, dataset, tracking failures,
    keyframes and skipped or handed-over mapping turns."""
    st = rec.state
    return {"status": status, "dataset": str(getattr(dataset, "root", "")),
            "kind": rec.cfg.dataset, "errors": {},
            "tracking": {"failures": len(st.failures),
                         "failed_frames": [[i, r] for i, r in st.failures]},
            "mapping": {"keyframes": len(st.keyframes), "skipped_frames": st.skipped_mapping,
                        "handed_over": [list(h) for h in st.handed_over]}}


def _add_trajectory_metrics(metrics: dict, rec, dataset, gt: np.ndarray) -> np.ndarray:
    """``metrics["trajectory"]`` of the poses so far against GT (where >= 3 frames have GT);
    returns the frames' has-GT mask."""
    st = rec.state
    have_gt = np.isfinite(gt.reshape(len(gt), -1)).all(1)
    if have_gt.sum() >= 3 and len(st.poses) >= 3:
        try:
            metrics["trajectory"] = trajectory_metrics(
                dataset.timestamps(), gt, rec.stamps, rec.poses,
                rpe_delta=min(30, len(st.poses) - 1))
        except Exception as e:  # noqa: BLE001
            metrics["errors"]["trajectory"] = f"{type(e).__name__}: {e}"
    return have_gt


def stopped_metrics(rec, dataset, gt: np.ndarray, status: str,
                    error: BaseException) -> dict:
    """metrics.json of a run that stopped early (its :class:`RunRecord` ``rec``): what ran
    (its trajectory against GT, the tracking record, the timings); the map figures need the
    finish (``--resume``)."""
    metrics = _run_record(rec, dataset, status)
    metrics.update(error=f"{type(error).__name__}: {error}",
                   frames_done=len(rec.state.poses), frames=len(dataset))
    _add_trajectory_metrics(metrics, rec, dataset, gt)
    if rec.timing:
        metrics["timing"] = dict(rec.timing)
    return metrics


def finish_run(rec, out: RunFolder, dataset, gt: np.ndarray) -> dict:
    """Mesh, renders and metrics of a finished run, from its :class:`RunRecord` ``rec``, into
    its run folder ``out``; returns the metrics (also put in ``rec.metrics``).

    Each part is guarded on its own: a failed mesh or metric is recorded in metrics.json
    (``errors``) and the others are still written, so a run always leaves a complete folder.
    """
    import trimesh

    from neslam.slam.map_eval import mesh_floaters
    from neslam.slam.mesh import mesh_from_config

    cfg, st = rec.cfg, rec.state
    t0 = time.perf_counter()
    parts: dict = {}  # seconds of each part of the finish
    metrics = _run_record(rec, dataset, "finished")
    metrics["mapping_only"] = cfg.mapping_only
    metrics["tracking"].update(
        lr=cfg.tracking.lr,  # random pixels; keypoints at lr x keypoint_lr_scale
        keypoint_lr_scale=cfg.tracking.keypoint_lr_scale, selector=cfg.tracking.selector,
        motion_prior=cfg.tracking.motion_prior)
    metrics["tracking"].update(rec.tracking)
    metrics["mapping"].update(window=cfg.mapping.window, prior_online_updates=st.prior_updates,
                              prior_fallbacks=st.prior_fallbacks, **rec.mapping)
    mesh = trimesh.Trimesh()
    if cfg.output.mesh and rec.field is not None:
        stats: dict = {}
        with _timed(parts, "mesh"):
            try:
                mesh = mesh_from_config(rec.field, st.keyframes, cfg, stats=stats, state=st)
            except Exception as e:  # noqa: BLE001 - recorded, the rest of the outputs still matter
                metrics["errors"]["mesh"] = f"{type(e).__name__}: {e}"
        out.write_mesh(mesh)
        metrics["mesh"] = {"vertices": int(len(mesh.vertices)), "faces": int(len(mesh.faces)),
                           "faces_removed": stats}
        if len(mesh.faces):
            with _timed(parts, "mesh_views"):
                try:
                    metrics["mesh"]["floaters_pct"] = mesh_floaters(
                        mesh, st.keyframes, cfg.output.floater_tol, cfg.seed)
                    out.write_mesh_views(mesh, mesh_view_poses(
                        [p.numpy() for p in st.poses], mesh, cfg.output.mesh_views),
                        frame_intrinsics(dataset))
                except Exception as e:  # noqa: BLE001
                    metrics["errors"]["mesh_views"] = f"{type(e).__name__}: {e}"

    if rec.field is not None and st.poses:
        with _timed(parts, "map_metrics"):
            try:
                metrics["image"] = map_metrics(rec, dataset, mesh)
            except Exception as e:  # noqa: BLE001
                metrics["errors"]["image"] = f"{type(e).__name__}: {e}"
        with _timed(parts, "renders"):
            try:
                metrics.setdefault("image", {}).update(render_frames(rec, out, dataset))
            except Exception as e:  # noqa: BLE001
                metrics["errors"]["renders"] = f"{type(e).__name__}: {e}"

    have_gt = _add_trajectory_metrics(metrics, rec, dataset, gt)
    gt_mesh = Path(getattr(dataset, "root", "")) / "mesh.ply"
    if gt_mesh.is_file() and len(mesh.faces) and have_gt.any():
        with _timed(parts, "reconstruction"):
            try:
                poses = gt[have_gt][:: max(1, int(have_gt.sum()) // 50)]
                metrics["reconstruction"] = reconstruction_metrics(
                    gt_mesh, mesh, poses, dataset.intrinsics, seed=cfg.seed)
            except Exception as e:  # noqa: BLE001
                metrics["errors"]["reconstruction"] = f"{type(e).__name__}: {e}"
    if rec.keypoint_net is not None:
        # the detector as refinement left it: reusable with KeypointNet.load
        try:
            rec.keypoint_net.save(out.root / "keypoint_net_refined.pt", half=False,
                                  meta={"refined_on": str(getattr(dataset, "root", "")),
                                        "refinements": rec.keypoint_refinements})
        except Exception as e:  # noqa: BLE001
            metrics["errors"]["keypoint_net"] = f"{type(e).__name__}: {e}"
    if rec.resumed_at is not None:
        metrics["resumed_at"] = rec.resumed_at  # the timings are of the resumed part
    metrics["timing"] = dict(rec.timing)
    # the finish's own peak (mesh, renders) counts: the loop's record was taken before it
    metrics["timing"]["peak_rss_mb"] = max(rec.timing.get("peak_rss_mb", 0.0), peak_rss_mb())
    metrics["timing"]["finish_threads"] = thread_count(cfg.output.threads)
    metrics["timing"]["finish_s"] = time.perf_counter() - t0
    metrics["timing"]["finish_parts_s"] = parts
    begin = rec.started
    if begin is not None:
        # set-up, frame loop and this finish: what a user waits for, less the imports
        run_s = time.perf_counter() - begin
        metrics["timing"]["run_s"] = run_s
        metrics["timing"]["run_s_per_frame"] = run_s / max(len(st.poses), 1)
    proc = process_seconds()
    if proc is not None:
        # the whole process so far, start-up and imports included: the speed figure a user
        # of `neslam run` waits for
        metrics["timing"]["process_s"] = proc
        metrics["timing"]["process_s_per_frame"] = proc / max(len(st.poses), 1)
    rec.metrics = metrics
    out.write_metrics(metrics)
    if cfg.output.report:
        from neslam.slam.report import write_report

        try:  # after metrics.json: the report shows them
            write_report(out.root)
        except Exception as e:  # noqa: BLE001 - the run's results are written already
            metrics["errors"]["report"] = f"{type(e).__name__}: {e}"
            out.write_metrics(metrics)
    for name, err in metrics["errors"].items():
        log.warning(f"{name}: {err}")
    return metrics
