"""NeSLAM: tracking and mapping over an RGB-D sequence, sequential or in two threads.

Sequential mode: each frame is tracked, then mapped if it is a mapping frame. Parallel mode:
the caller's thread tracks while a mapper thread optimises the map on queued mapping frames,
on a fixed schedule, so that ``--parallel --seed S`` gives the same result twice: with ``k``
the latest mapping frame before frame ``k + q``, that frame tracks against the map after
``(q - 1) / mapping.every`` of job ``k``'s iterations once that is past the job's fine stage
(:func:`consistent_from`), and against the previous job's last map before that, waiting for
the map if the mapper is not there yet; the refined keyframe poses of the
jobs finished by then are taken up at the same point. The mapper owns the live field and
publishes frozen copies between iterations, and each job carries the keyframe list as it was
when it was queued, so neither thread reads what the other changes. Both modes are
deterministic for a seed; they differ because the parallel tracker sees each map one frame's
share of mapping iterations earlier.
"""

from __future__ import annotations

import contextlib
import copy
import logging
import math
import os
import queue
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from neslam import __version__
from neslam.data.frame import RGBDDataset, RGBDFrame
from neslam.data.preflight import preflight
from neslam.errors import (
    ConfigError,
    DataError,
    OutputError,
    RunInterrupted,
    ShapeError,
)
from neslam.geometry import orthonormalize
from neslam.logs import environment, progress_bar, run_log
from neslam.slam.checkpoint import restore
from neslam.slam.config import SLAMConfig
from neslam.slam.frontend import TrackingFrontEnd
from neslam.slam.keyframes import Keyframe, frame_points, is_keyframe, select_window
from neslam.slam.mapper import Mapper
from neslam.slam.mesh import cull_depth
from neslam.slam.outputs import RUN_FILE, RunFolder, peak_rss_mb, prepare_folder
from neslam.slam.priors import DepthPrior, PixelSelector, RandomPixelSelector, prior_from_config
from neslam.slam.record import RunRecord

log = logging.getLogger("neslam.slam")


def consistent_from(iters: int, fine_ratio: float) -> int:
    """Iterations of a mapping job after which its map is fit to track against: the end of
    its fine stage. Before it the mid stage has moved the mid grid under a fine residual
    fitted to the old one, and the fine SDF (mid + residual) counts the change twice."""
    return max(int(iters * fine_ratio), 1)


def publish_points(iters: int, every: int, fine_ratio: float = 0.0) -> list[int]:
    """Iteration counts after which a parallel mapping job of ``iters`` iterations publishes
    its map for the ``every - 1`` frames tracked while it runs (see ``NeSLAM._map_key``)."""
    start = consistent_from(iters, fine_ratio)
    return sorted({q * iters // every for q in range(1, every)} - {iters}
                  - set(range(start)))


def dataset_kind(dataset: RGBDDataset) -> str:
    """Preset family of a dataset: synthetic scenes are TUM-layout folders with a GT mesh."""
    root = Path(getattr(dataset, "root", "."))
    if (root / "mesh.ply").is_file() or (root / "depth_clean.txt").is_file():
        return "synthetic"
    name = type(dataset).__name__.lower()
    for kind in ("tum", "replica", "scannet"):
        if kind in name:
            return kind
    log.warning(f"dataset type {type(dataset).__name__} is none neslam knows: the replica "
                f"preset's settings are used (set dataset=tum|replica|scannet|synthetic, or "
                f"feed frames to neslam.SLAM with a preset)")
    return "replica"


def dataset_info(dataset: RGBDDataset) -> dict:
    """What a run folder records of its frames, to reopen them (``--resume``) and to tell
    other frames apart."""
    try:
        stamps = np.asarray(dataset.timestamps(), dtype=np.float64)
    except NotImplementedError:  # a user's dataset without timestamps: told apart by length
        stamps = np.full(1, np.nan)
    root = getattr(dataset, "root", None)
    return {"root": str(Path(root).resolve()) if root is not None else None,
            "type": type(dataset).__name__, "frames": len(dataset),
            "resolution": list(getattr(dataset, "resolution", None) or []) or None,
            "stride": getattr(dataset, "stride", 1),
            "max_frames": getattr(dataset, "max_frames", None),
            "first_stamp": _stamp(stamps[0]), "last_stamp": _stamp(stamps[-1])}


def reopen_dataset(info: dict) -> RGBDDataset:
    """The frames :func:`dataset_info` described, opened again (``--resume``, the report)."""
    from neslam.data import open_dataset

    if not info.get("root"):
        raise DataError("the run does not say which dataset it used")
    res = info.get("resolution")
    return open_dataset(info["root"], resolution=tuple(res) if res else None,
                        stride=info.get("stride") or 1, max_frames=info.get("max_frames"))


def _stamp(t: float) -> float | None:
    return round(float(t), 6) if np.isfinite(t) else None


def check_device(name: str) -> None:
    """A :class:`ConfigError` unless torch can use device ``name`` on this machine."""
    if not name.startswith("cuda"):
        return
    if not torch.cuda.is_available():
        why = "this torch is a CPU build" if torch.version.cuda is None else "no GPU was found"
        raise ConfigError("device", f"'{name}' is not available ({why}); use --device cpu")
    index = torch.device(name).index
    if index is not None and index >= torch.cuda.device_count():
        raise ConfigError("device", f"'{name}' does not exist: this machine has "
                                    f"{torch.cuda.device_count()} CUDA device(s)")


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@dataclass
class RunState:
    stamps: list = field(default_factory=list)
    poses: list = field(default_factory=list)  # (4, 4) float64 tensors, camera-to-world
    indices: list = field(default_factory=list)
    keyframes: list = field(default_factory=list)
    failures: list = field(default_factory=list)  # (index, reason)
    skipped_mapping: list = field(default_factory=list)
    # mapping turns of frames without usable depth, each taken by the next usable frame:
    # (frame that passed it, frame that took it or None while owed)
    handed_over: list = field(default_factory=list)
    skipped_frames: list = field(default_factory=list)
    last_kf: int | None = None
    queued: int = 0  # mapping jobs submitted
    mapped: int = 0  # mapping jobs finished
    prior_updates: int = 0  # online steps of the depth completion net
    prior_fallbacks: int = 0  # frames too sparse for the net that got the sensor prior
    position: dict = field(default_factory=dict)  # frame index -> its place in poses
    # bundle adjustment: {frame index: refined pose} from the mapper, not yet applied
    refined: dict = field(default_factory=dict)
    # parallel mode: frame index -> the (mapping frame, iterations done) key of the map it
    # was tracked against
    track_map: dict = field(default_factory=dict)
    # frame index -> its depth prior every CULL_STRIDE-th pixel (mesh.cull_frames: all)
    cull_depths: dict = field(default_factory=dict)

    def pose_array(self) -> np.ndarray:
        """``(N, 4, 4)`` float64 camera-to-world poses of the tracked frames."""
        return torch.stack(self.poses).numpy() if self.poses else np.zeros((0, 4, 4))

    def pose_of(self, index: int) -> torch.Tensor | None:
        """The ``(4, 4)`` float64 pose of frame ``index``, None where it was not tracked."""
        p = self.position.get(index)
        return None if p is None else self.poses[p]


class NeSLAM:
    """The system. ``NeSLAM(cfg).run(dataset, out_dir)`` writes a run folder, returns metrics.

    Args:
        cfg: configuration (defaults if None); ``device`` overrides ``cfg.device``.
        depth_prior: hook ``frame -> (D, S)`` (default: raw depth + sensor-model S).
        pixel_selector: hook ``(frame, n) -> uv (n, 2)`` for tracking (default: uniform among
            valid-depth pixels).
    """

    def __init__(self, cfg: SLAMConfig | None = None, device: str | None = None,
                 depth_prior: DepthPrior | None = None,
                 pixel_selector: PixelSelector | None = None):
        cfg = copy.deepcopy(cfg) if cfg is not None else SLAMConfig()
        if device is not None:
            cfg.device = device
        cfg.validate()
        check_device(cfg.device)
        self.cfg = cfg
        self.device = torch.device(cfg.device)
        self.depth_prior = depth_prior or prior_from_config(cfg.prior, cfg.device)
        self.pixel_selector = pixel_selector or RandomPixelSelector(cfg.seed, cfg.tracking.edge)
        self.field = None
        self.out: RunFolder | None = None
        self.front: TrackingFrontEnd | None = None  # made for each run (_init_run_state)
        self.stage_s: dict[str, float] = {}  # seconds per stage of the frame loop
        self._stop_signal: str | None = None  # set by Ctrl-C / SIGTERM during run()
        self._worker_error: list = []
        self.command: list[str] | None = None  # what started the run, for run.json / log.txt
        # a live viewer (neslam.slam.viewer.LiveViewer): shown each frame, reads state only
        self.viewer = None

    # --- set-up ------------------------------------------------------------------------------
    def _make_field(self, points_w: torch.Tensor, pose: torch.Tensor):
        from neslam.field import NeuralField

        fcfg = replace(self.cfg.field, seed=self.cfg.seed)
        if points_w.shape[0] == 0:
            # no depth in the first frame: a room-sized box in front of the camera
            ahead = pose[:3, 3] + 2.0 * pose[:3, 2]
            points_w = torch.stack([ahead - 2.5, ahead + 2.5])
        field_ = NeuralField.from_points(points_w.float().cpu(), fcfg,
                                         margin=self.cfg.mapping.bounds_margin, pretrained=False)
        try:
            field_.load_pretrained_decoders(self.cfg.decoder_weights or None)
        except DataError as e:
            # Untrained frozen decoders would map nothing: learn them online instead.
            log.warning(f"{e}; geometry decoders are trained online instead")
            for p in field_.geometry_decoder_parameters():
                p.requires_grad_(True)
        field_ = field_.to(self.device)
        if fcfg.free_space_init:
            field_.init_free_space()
        return field_

    @contextlib.contextmanager
    def _stage(self, name: str):
        """Add the block's wall time to ``stage_s[name]`` (the tracking thread's stages)."""
        t = time.perf_counter()
        try:
            yield
        finally:
            self.stage_s[name] = self.stage_s.get(name, 0.0) + time.perf_counter() - t

    def _note(self, line: str) -> None:
        log.info(line)  # into log.txt during a run (neslam.logs.run_log); stderr with -v

    def _prepare(self, frame: RGBDFrame, pose: torch.Tensor) -> Keyframe:
        D, S = self.depth_prior(frame)
        D = torch.as_tensor(D, dtype=torch.float32)
        S = torch.as_tensor(S, dtype=torch.float32)
        if D.shape != (frame.height, frame.width) or S.shape != D.shape:
            raise ShapeError(f"depth prior of frame {frame.index}: D {tuple(D.shape)}, S "
                             f"{tuple(S.shape)}, expected {(frame.height, frame.width)}")
        ok = torch.isfinite(D) & (D > 0) & torch.isfinite(S) & (S > 0)
        D = torch.where(ok, D, torch.zeros_like(D))
        S = torch.where(ok, S, torch.zeros_like(S))
        color = torch.from_numpy(np.ascontiguousarray(frame.color, dtype=np.float32))
        mask = (None if frame.image_mask is None
                else torch.from_numpy(np.ascontiguousarray(frame.image_mask, dtype=bool)))
        return Keyframe(frame.index, float(frame.timestamp), color.to(self.device),
                        D.to(self.device), S.to(self.device), pose.to(self.device).float(),
                        frame.intrinsics, mask)

    # --- the two jobs ------------------------------------------------------------------------
    def _map(self, kf: Keyframe, first: bool, kfs: list | None = None) -> None:
        """One mapping job on ``kf``; ``kfs`` is the keyframe list as the job was queued
        (parallel mode: shallow copies, so bundle adjustment never moves the tracker's)."""
        m = self.cfg.mapping
        pts = frame_points(kf, 4096, self._gen_kf)
        self.mapper.grow_bounds(pts)
        if kfs is None:
            with self._lock:
                kfs = list(self.state.keyframes)
        window = select_window(kfs, kf, self.cfg.mapping.window, self._gen_kf,
                              n_global=m.global_keyframes)
        iters = m.first_iters if first else m.iters
        on_iter = None
        if self.cfg.mode == "parallel" and not first:
            stops = set(publish_points(iters, m.every, m.fine_ratio))

            def on_iter(done: int) -> None:  # in the mapper thread, between iterations
                if done in stops:
                    self._publish((kf.index, done), copy.deepcopy(self.field), None)

        # the first call runs before tracking starts: nothing else needs the cores
        parts = self.mapper.optimize(window, iters, on_iter,
                                     threads=m.first_threads if first else 1)
        if parts.get("rolled_back"):
            self._note(f"frame {kf.index}: the map went non-finite while mapping; this mapping "
                       f"call was rolled back")
        elif parts.get("skipped_nonfinite"):
            self._note(f"frame {kf.index}: {parts['skipped_nonfinite']} mapping iterations had "
                       f"a non-finite loss and were skipped")
        refined = {i: T.detach().double().cpu() for i, T in self.mapper.refined.items()}
        if self.cfg.mode == "parallel":
            self._publish((kf.index, iters), copy.deepcopy(self.field), refined)
        else:
            self.state.refined.update(refined)
            self.state.mapped += 1

    def _final_mapping(self, iters: int | None = None) -> None:
        """``iters`` (default ``mapping.final_iters`` per keyframe) colour-stage iterations over
        every keyframe: the window only ever held the recent part of the run, and what it trained
        later wrote over the shared decoder and hashed colour of the parts the camera had left."""
        kfs = self.state.keyframes
        iters = (round(self.cfg.mapping.final_iters * len(kfs)) if iters is None
                 else int(iters))
        if iters <= 0 or self.field is None or not kfs:
            return
        t = time.perf_counter()
        parts = self.mapper.optimize(list(kfs), iters, final=True)
        dt = time.perf_counter() - t
        # after the frame loop, so not in wall_s: timings report it on its own
        self._final_mapping_s = getattr(self, "_final_mapping_s", 0.0) + dt
        self._final_mapping_iters = getattr(self, "_final_mapping_iters", 0) + iters
        log.info(f"final mapping: {iters} iterations over {len(kfs)} keyframes in {dt:.1f} s")
        if parts.get("rolled_back"):
            self._note("the final mapping went non-finite and was rolled back")

    def _publish(self, key: tuple[int, int], field_copy, refined: dict | None) -> None:
        """Parallel mode: the map after ``key = (mapping frame, iterations done)``; a job's
        last key carries its refined poses (``refined`` not None) and counts it as mapped."""
        with self._cond:
            self._published[key] = (field_copy, refined)
            if refined is not None:
                self.state.mapped += 1
            self._cond.notify_all()

    # --- the run -----------------------------------------------------------------------------
    def run(self, dataset: RGBDDataset, out_dir: str | Path, overwrite: bool = False,
            resume: bool = False) -> RunRecord:
        """Run over ``dataset`` into the run folder ``out_dir``; returns its
        :class:`~neslam.slam.record.RunRecord` (indexing it reads the metrics).

        A non-empty ``out_dir`` is refused unless ``overwrite`` (clears it first) or
        ``resume`` (continues the stopped run there from its checkpoint; the configuration
        is the checkpoint's). Every frame's files are checked before the first frame. On
        Ctrl-C or SIGTERM the run stops after the current frame, saves its trajectory, a
        checkpoint and the metrics of what ran, and raises :class:`RunInterrupted`.
        """
        self._t_begin = time.perf_counter()
        out_dir = Path(out_dir)
        if len(dataset) == 0:
            raise DataError("dataset has no frames", getattr(dataset, "root", None))
        ckpt = None
        if resume:
            ckpt = self._load_resume(out_dir, dataset)
        if self.cfg.dataset == "auto":
            self.cfg = replace(self.cfg, dataset=dataset_kind(dataset))
        cfg = self.cfg
        gt = dataset.gt_poses()
        if cfg.mapping_only and not np.isfinite(gt.reshape(len(gt), -1)).all(1).any():
            raise DataError("mapping-only mode needs ground-truth poses; this dataset has none",
                            getattr(dataset, "root", None))
        preflight(dataset)
        self._dataset = dataset_info(dataset)
        prepare_folder(out_dir, overwrite=overwrite, resume=resume)
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)
        self.out = RunFolder(out_dir)
        if not resume:
            self.out.write_config(cfg)
        self._init_run_state()
        start = restore(self, ckpt) if ckpt is not None else 0
        self.front.bind(self._note, self._stage)  # a restored one comes without them
        self._resumed_at = start if resume else None
        self._next_frame, self._at_boundary = start, True
        self.out.begin_trajectory(self.state.stamps, self.state.pose_array())
        self.out.write_status(status="running", pid=os.getpid(), host=socket.gethostname(),
                              frames=len(dataset), frames_done=start, dataset=self._dataset,
                              command=self.command or sys.argv, version=__version__,
                              **({"resumed_at": start} if resume else {"started": _now()}))
        with run_log(self.out.log_path, self._log_header(dataset, start, resume)):
            return self._run_frames(dataset, gt, start)

    def _log_header(self, dataset: RGBDDataset, start: int, resume: bool) -> list[str]:
        from neslam.slam.config import config_to_yaml

        return [f"command: {' '.join(self.command or sys.argv)}",
                f"{'resumed at frame ' + str(start) if resume else 'started'}: {len(dataset)} "
                f"frames of {self._dataset['root']} ({self._dataset['type']})",
                *environment(), f"device: {self.cfg.device}, mode: {self.cfg.mode}",
                "config:", *("  " + x for x in config_to_yaml(self.cfg).splitlines())]

    def _run_frames(self, dataset: RGBDDataset, gt: np.ndarray, start: int) -> RunRecord:
        t_start = time.perf_counter()
        cpu_start = time.process_time()  # every thread's CPU time: the cores the loop used
        try:
            with self._stop_handlers():
                self._frames(dataset, gt, start)
        except BaseException as e:
            self._stopped(dataset, gt, e, time.perf_counter() - t_start)
        self._loop_cpu_s = time.process_time() - cpu_start
        self._take_up_refined(None)  # parallel: the jobs that finished after the last frame
        self._apply_refined()
        wall = time.perf_counter() - t_start
        self._write_trajectory()
        try:
            self._final_mapping()
            self._checkpoint(in_loop=False)  # the finished map: `neslam render` / `neslam mesh`
            summary = self._finish(dataset, gt, wall)
            if self.viewer is not None and (self.out.root / "mesh.ply").is_file():
                import trimesh

                self._to_viewer("finish", trimesh.load(self.out.root / "mesh.ply",
                                                        process=False))
        except BaseException as e:
            self.out.write_status(status="failed", error=f"finish: {type(e).__name__}: {e}")
            raise
        self.out.write_status(status="finished", frames_done=len(dataset), finished=_now())
        return summary

    def _init_run_state(self) -> None:
        cfg = self.cfg
        self.state = RunState()
        self.stage_s = {}
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._gen_kf = torch.Generator().manual_seed(cfg.seed + 3)  # the mapping jobs'
        self._gen_prior = torch.Generator().manual_seed(cfg.seed + 5)  # the tracking thread's
        # parallel mode: (mapping frame, iterations done) -> (field copy, refined poses or
        # None before the job's end); the jobs queued, in order; the key tracking uses
        self._published: dict = {}
        self._map_jobs: list[int] = []
        self._tracked_map: tuple[int, int] | None = None
        self._applied: set[int] = set()  # jobs whose refined poses were taken up
        self._worker_error: list = []
        self._last_checkpoint = time.perf_counter()
        self.front = TrackingFrontEnd.from_config(cfg, self.device, self.pixel_selector,
                                                  self._note, self._stage)

    def _load_resume(self, out_dir: Path, dataset: RGBDDataset) -> dict:
        """The checkpoint of a stopped run in ``out_dir``, checked against ``dataset``; the
        run's configuration becomes the checkpoint's."""
        from neslam.slam.checkpoint import checkpoint_path, load_checkpoint

        info = RunFolder(out_dir).read_status() if (out_dir / RUN_FILE).is_file() else {}
        if not info:
            raise OutputError(f"no {RUN_FILE}: not a neslam run folder to resume", out_dir)
        if info.get("status") == "finished":
            raise OutputError("this run already finished; nothing to resume", out_dir)
        pid = info.get("pid")
        if info.get("status") == "running" and info.get("host") == socket.gethostname() \
                and isinstance(pid, int) and pid != os.getpid() and _alive(pid):
            raise OutputError(f"this run is still going (process {pid})", out_dir)
        ckpt = load_checkpoint(checkpoint_path(out_dir), map_location=self.device)
        want, have = ckpt["dataset"], dataset_info(dataset)
        if (want["frames"], want["first_stamp"], want["last_stamp"]) != \
                (have["frames"], have["first_stamp"], have["last_stamp"]):
            raise DataError(f"not the frames this run started on ({want['frames']} frames of "
                            f"{want['root']}; got {have['frames']} of {have['root']})",
                            out_dir / RUN_FILE)
        self.cfg = SLAMConfig.from_saved(ckpt["config"])
        return ckpt

    @contextlib.contextmanager
    def _stop_handlers(self):
        """Ctrl-C / SIGTERM ask the frame loop to stop at the next frame boundary (a second
        Ctrl-C stops at once); only in the main thread, where Python delivers signals."""
        self._stop_signal = None
        if threading.current_thread() is not threading.main_thread():
            yield
            return

        def handler(signum, _frame):
            if self._stop_signal is not None and signum == signal.SIGINT:
                raise KeyboardInterrupt
            self._stop_signal = signal.Signals(signum).name

        old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield
        finally:
            for s, h in old.items():
                signal.signal(s, h)

    def _checkpoint(self, in_loop: bool = True) -> bool:
        """checkpoint.pt of the state before frame ``_next_frame`` (parallel mode: once the
        mapper has finished every queued job, so that nothing moves while it is saved).
        ``in_loop=False``: the finished map's, timed apart from the frame loop's stages."""
        from neslam.slam.checkpoint import checkpoint_path, save_checkpoint

        if not self._mapper_idle():
            return False
        t = time.perf_counter()
        nbytes = save_checkpoint(self, checkpoint_path(self.out.root), self._next_frame,
                                 self._dataset)
        if in_loop:
            self.stage_s["checkpoint"] = self.stage_s.get("checkpoint", 0.0) \
                + time.perf_counter() - t
        else:
            self._final_checkpoint_s = time.perf_counter() - t
        self._last_checkpoint = time.perf_counter()
        self.out.write_status(frames_done=self._next_frame,
                              checkpoint={"next_frame": self._next_frame, "time": _now(),
                                          "mb": round(nbytes / 2**20, 1)})
        return True

    def _maybe_checkpoint(self, n: int) -> None:
        o = self.cfg.output
        if self._next_frame >= n:
            return  # the end: the final checkpoint follows
        if (o.checkpoint_every and self._next_frame % o.checkpoint_every == 0) or \
                time.perf_counter() - self._last_checkpoint >= o.checkpoint_s:
            self._checkpoint()

    def _stopped(self, dataset: RGBDDataset, gt: np.ndarray, error: BaseException,
                 wall: float) -> None:
        """The frame loop stopped early (a signal, an error): keep what ran, then raise.

        At a frame boundary (a stop signal, a frame that failed to load) the state is
        consistent and a checkpoint is saved; after a fault inside a frame the last
        checkpoint stands. The trajectory, the metrics of the frames that ran and the
        folder's status are written either way.
        """
        from neslam.slam.outputs import stopped_metrics

        interrupted = isinstance(error, (RunInterrupted, KeyboardInterrupt))
        status = "interrupted" if interrupted else "failed"
        saved = False
        try:
            if self._at_boundary and self._next_frame > 0:
                saved = self._checkpoint(in_loop=False)
            self._take_up_refined(None)
            self._apply_refined()
            self._write_trajectory()
            metrics = stopped_metrics(self.record(wall), dataset, gt, status, error)
            self.out.write_metrics(metrics)
            self.out.write_status(status=status, error=f"{type(error).__name__}: {error}",
                                  frames_done=len(self.state.poses),
                                  checkpoint_saved_now=saved)
        finally:
            self.out.close_trajectory()
        ckpt = self.out.read_status().get("checkpoint")
        where = (f"continue with: neslam run --resume {self.out.root}" if ckpt
                 else "no checkpoint was saved yet")
        self._note(f"{status} after {len(self.state.poses)} of {len(dataset)} frames: "
                   f"{type(error).__name__}: {error}")
        if interrupted:
            raise RunInterrupted(
                f"{getattr(error, 'signal_name', None) or 'interrupted'}: stopped after "
                f"{len(self.state.poses)} of {len(dataset)} frames; trajectory, metrics"
                f"{' and checkpoint' if ckpt else ''} saved in {self.out.root}; {where}",
                getattr(error, "signal_name", "SIGINT")) from None
        log.warning(f"{len(self.state.poses)} frames kept in {self.out.root}; "
                    + (f"after fixing the fault, continue with: neslam run --resume "
                       f"{self.out.root}" if ckpt else "no checkpoint was saved yet"))
        raise error

    def _frames(self, dataset: RGBDDataset, gt: np.ndarray, start: int = 0) -> None:
        st = self.state
        bar = progress_bar(range(start, len(dataset)), desc="neslam run", unit="frame",
                           dynamic_ncols=True, initial=start, total=len(dataset))
        self._open_loop()
        try:
            for i in bar:
                if self._stop_signal:
                    raise RunInterrupted(f"{self._stop_signal} received", self._stop_signal)
                with self._stage("load"):
                    frame = dataset[i]
                self._step(i, frame)
                self._to_viewer("frame", self, i, frame)
                self._maybe_checkpoint(len(dataset))
                bar.set_postfix(kf=len(st.keyframes), fail=len(st.failures))
        finally:
            self._close_loop()
            bar.close()

    def _to_viewer(self, method: str, *args) -> None:
        """Call the viewer's ``method`` (``frame`` or ``finish``); a viewer that fails is
        dropped with a warning, the run goes on."""
        if self.viewer is None:
            return
        try:
            with self._stage("viewer"):
                getattr(self.viewer, method)(*args)
        except Exception as e:  # the viewer is never worth a run
            log.warning(f"viewer stopped: {type(e).__name__}: {e}")
            self.viewer = None

    # --- the frame loop, one step at a time (the folder runner and neslam.SLAM) ------------
    def _open_loop(self) -> None:
        """Before the first :meth:`_step`: the mapping job queue (the mapper thread starts
        with the first frame in parallel mode)."""
        self._jobs: queue.Queue = queue.Queue()
        self._mapper_thread: threading.Thread | None = None

    def _step(self, i: int, frame: RGBDFrame) -> None:
        """Frame ``i``: track it and schedule its mapping; a mapper fault is raised here."""
        self._at_boundary = False
        self._frame(i, frame, None, self._jobs)
        if self.cfg.mode == "parallel" and self._mapper_thread is None:
            self._mapper_thread = threading.Thread(
                target=self._worker, args=(self._jobs, self._worker_error),
                name="neslam-mapper", daemon=True)
            self._mapper_thread.start()
        if self._worker_error:
            raise self._worker_error[0]
        self._at_boundary, self._next_frame = True, i + 1

    def _mapper_idle(self) -> bool:
        """Wait until the mapper has finished every queued job (parallel mode), so that the
        map holds still; False where it failed instead."""
        with self._cond:
            while self.state.mapped < self.state.queued and not self._worker_error:
                self._cond.wait(timeout=1.0)
        return not self._worker_error

    def _wait_for_mapper(self) -> None:
        """:meth:`_mapper_idle`, re-raising the mapper's fault."""
        if not self._mapper_idle():
            raise self._worker_error[0]

    def _close_loop(self) -> None:
        """After the last :meth:`_step`: the mapper finishes its queue and stops."""
        thread, self._mapper_thread = getattr(self, "_mapper_thread", None), None
        if thread is not None:
            self._jobs.put(None)
            thread.join()
        if self._worker_error:
            raise self._worker_error[0]

    def _frame(self, i: int, frame: RGBDFrame, gt: np.ndarray, jobs: queue.Queue) -> None:
        """Track frame ``i`` and schedule its mapping."""
        cfg, st = self.cfg, self.state
        if cfg.mode == "parallel":
            with self._stage("wait_for_map"):
                self._take_map(i, self._worker_error)
            st.track_map[i] = self._tracked_map
        self._apply_refined()
        pose = self._frame_pose(frame, gt, i)
        if pose is None:
            return
        n_fallbacks = getattr(self.depth_prior, "fallbacks", 0)
        with self._stage("prior"):
            kf = self._prepare(frame, pose)
        st.prior_fallbacks += getattr(self.depth_prior, "fallbacks", 0) - n_fallbacks
        front = self.front
        det = front.detect(kf)
        odo_frame = front.odometry_frame(frame, kf)  # what the odometry reads, once a frame
        if not st.poses and self.field is None:
            self.field = self._make_field(frame_points(kf, 4096, self._gen_kf), kf.pose)
            self.mapper = Mapper.from_config(self.field, cfg, cfg.seed)
            self._track_field = self.field
        elif st.poses and not cfg.mapping_only:
            guess, odometry_ok = front.guess(odo_frame, st.poses, st.stamps)
            if st.mapped == 0:
                pose = guess  # nothing mapped yet: nothing to track against
            else:
                fld = self._track_field if cfg.mode == "parallel" else self.field
                pose, res = front.track(fld, frame, kf, guess, det, odometry_ok)
                if not res.ok:
                    st.failures.append((frame.index, res.reason))
            kf.pose = pose.to(self.device).float()
        front.remember(odo_frame, det, kf.pose, pose)
        self._record(i, kf, pose)
        n_kf = len(st.keyframes)
        self._schedule(kf, jobs)
        if len(st.keyframes) > n_kf:
            # in the tracking thread: the nets updated here are the ones it uses
            fld = self._track_field if cfg.mode == "parallel" else self.field
            front.keyframe(det, kf, fld)
            if getattr(self.depth_prior, "online", False):
                with self._stage("prior_online"):
                    self._update_prior(frame, kf, fld)

    def _record(self, i: int, kf: Keyframe, pose: torch.Tensor) -> None:
        """Frame ``i`` (prepared as ``kf``) and its tracked ``pose`` into the run state and
        the run folder."""
        cfg, st = self.cfg, self.state
        st.stamps.append(kf.timestamp)
        st.position[kf.index] = len(st.poses)
        st.poses.append(pose.double().cpu())
        st.indices.append(i)
        if cfg.mesh.cull and cfg.mesh.cull_frames == "all":
            st.cull_depths[kf.index] = cull_depth(kf.depth)
        if self.out is not None:
            self.out.append_pose(st.stamps[-1], st.poses[-1].numpy())

    def _apply_refined(self) -> None:
        """Hand the mapper's refined keyframe poses to the trajectory and to what tracking
        remembers of those frames (the next guess, the ICP references), in the tracking
        thread, so that it never sees them change mid-frame."""
        st = self.state
        with self._lock:
            refined, st.refined = st.refined, {}
            kf_index = {kf.index for kf in st.keyframes} if refined else set()
        if not refined:
            return
        from neslam.geometry import pose_inverse

        for kf in st.keyframes:  # parallel mode: the mapper refined copies of them
            if kf.index in refined:
                kf.pose = refined[kf.index].to(kf.pose)
        moved = {}
        for index, T in sorted(refined.items()):
            p = st.position.get(index)
            if p is None:
                continue
            # the frames tracked after a keyframe, up to the next one, move with it (ORB-SLAM
            # keeps them relative to their reference keyframe): otherwise every refined
            # keyframe leaves a step in the trajectory
            C = T @ pose_inverse(st.poses[p])
            st.poses[p] = moved[index] = T
            for q in range(p + 1, len(st.poses)):
                if st.indices[q] in kf_index:
                    break
                st.poses[q] = moved[st.indices[q]] = orthonormalize(C @ st.poses[q])
        if self.front is not None:
            self.front.move_frames(moved)

    def _frame_pose(self, frame: RGBDFrame, gt: np.ndarray, i: int) -> torch.Tensor | None:
        if self.cfg.mapping_only:
            if frame.pose is None or not np.isfinite(frame.pose).all():
                self.state.skipped_frames.append(i)
                self._note(f"frame {i}: no ground-truth pose, skipped (mapping-only)")
                return None
            return torch.from_numpy(np.asarray(frame.pose, dtype=np.float64))
        if not self.state.poses:
            # the first pose anchors the map; GT when known, so trajectories share a frame
            p = frame.pose if frame.pose is not None and np.isfinite(frame.pose).all() else None
            return torch.from_numpy(np.asarray(p, dtype=np.float64)) if p is not None \
                else torch.eye(4, dtype=torch.float64)
        return self.state.poses[-1]  # placeholder; replaced by tracking

    def _update_prior(self, frame: RGBDFrame, kf: Keyframe, fld) -> None:
        """Online step of the depth net on a keyframe against the map's rendered depth."""
        from neslam.geometry import pixel_rays
        from neslam.render import render_rays, sample_along_rays
        from neslam.slam.priors import sample_pixels

        r, n = self.cfg.render, self.cfg.prior.online_rays
        uv = sample_pixels(kf.depth > 0, n, self._gen_prior).to(self.device)
        K = kf.intrinsics.matrix_tensor(self.device)
        o, d = pixel_rays(uv[None], K, kf.pose[None])
        D = kf.depth[uv[:, 1].long(), uv[:, 0].long()]
        S = kf.std[uv[:, 1].long(), uv[:, 0].long()].clamp(min=r.surface_std_min)
        near = torch.full((n,), r.near, device=self.device)
        with torch.no_grad():
            t = sample_along_rays(near, torch.full_like(near, r.far), r.n_strat, r.n_surface,
                                  prior_depth=D, prior_std=S, perturb=False)
            target = render_rays(fld, o[0], d[0], t, "fine")["depth"]
        loss = self.depth_prior.update(frame, uv.cpu(), target.cpu())
        self.state.prior_updates += loss is not None

    def _schedule(self, kf: Keyframe, jobs: queue.Queue) -> None:
        cfg, st = self.cfg, self.state
        H, W = kf.depth.shape
        min_valid = max(int(cfg.mapping.min_valid_ratio * H * W), 1)
        first = st.last_kf is None
        turn = first or kf.index % cfg.mapping.every == 0
        owed = bool(st.handed_over) and st.handed_over[-1][1] is None
        if kf.n_valid < min_valid:
            st.skipped_mapping.append(kf.index)
            if turn and not owed:
                st.handed_over.append((kf.index, None))
            passed = "; its mapping turn goes to the next usable frame" if turn else ""
            self._note(f"frame {kf.index}: {kf.n_valid} valid depth pixels (< {min_valid}); "
                       f"not a keyframe{passed}")
            return
        if owed:
            st.handed_over[-1] = (st.handed_over[-1][0], kf.index)
            self._note(f"frame {kf.index}: maps in place of frame {st.handed_over[-1][0]}")
        if is_keyframe(kf.index, st.last_kf, cfg.mapping.keyframe_every, kf.n_valid, min_valid):
            with self._lock:
                st.keyframes.append(kf)
            st.last_kf = kf.index
        if not (turn or owed):
            return
        st.queued += 1
        if cfg.mode == "sequential":
            self._map(kf, first)
            return
        kfs = [copy.copy(k) for k in st.keyframes]
        job = next((k for k in kfs if k.index == kf.index), None) or copy.copy(kf)
        self._map_jobs.append(kf.index)
        if first:
            self._map(job, first, kfs)
            return
        jobs.put((job, kfs))

    def _map_key(self, i: int) -> tuple[int, int] | None:
        """Parallel mode: the map frame ``i`` tracks against, as (mapping frame, iterations).

        With ``k`` the latest mapping frame before ``i`` and ``q = i - k``: the map after
        ``floor((q - 1) * iters / every)`` of job ``k``'s iterations if that is at least
        :func:`consistent_from` (the end of the job's fine stage), else the previous job's
        last map; job ``k``'s last one from ``q = every + 1`` on (the first job, run before
        any tracking, always its last). Each frame thus tracks against a map that lags what
        the sequential mode would use by one frame's share of mapping iterations, or by the
        rest of a job still in its mid / fine stages, while that job runs beside it.
        """
        jobs = [k for k in self._map_jobs if k < i]
        if not jobs:
            return None
        m = self.cfg.mapping
        k = jobs[-1]
        if len(jobs) == 1:  # the first job: mapped before frame 1 was tracked
            return (k, m.first_iters)
        done = (i - k - 1) * m.iters // m.every
        if done < consistent_from(m.iters, m.fine_ratio):
            prev = jobs[-2]
            return (prev, m.first_iters if len(jobs) == 2 else m.iters)
        return (k, min(done, m.iters))

    def _take_map(self, i: int, errors: list) -> None:
        """Parallel mode: before frame ``i``, switch tracking to the map :meth:`_map_key`
        names, waiting for it, and take up the refined poses of the jobs finished by then.
        The schedule alone decides: no timing."""
        key = self._map_key(i)
        if key is None or key == self._tracked_map:
            return
        with self._cond:
            while key not in self._published and not errors:
                self._cond.wait(timeout=1.0)
            if errors:
                raise errors[0]
            self._take_up_refined(key)
            self._track_field = self._published[key][0]
            for k in [k for k in self._published if k < key]:
                del self._published[k]
        self._tracked_map = key

    def _take_up_refined(self, upto: tuple[int, int] | None) -> None:
        """Parallel mode: queue for :meth:`_apply_refined` the refined poses of the finished
        jobs published up to key ``upto`` (None: all) not yet taken up, in job order, so a
        later job's refinement wins."""
        for k in sorted(self._published):
            refined = self._published[k][1]
            if (upto is None or k <= upto) and refined is not None and k[0] not in self._applied:
                self.state.refined.update(refined)
                self._applied.add(k[0])

    def _worker(self, jobs: queue.Queue, errors: list) -> None:
        while True:
            job = jobs.get()
            if job is None:
                return
            try:
                self._map(job[0], first=False, kfs=job[1])
            except BaseException as e:  # re-raised in the tracking thread
                errors.append(e)
                with self._cond:
                    self.state.mapped += 10**9
                    self._cond.notify_all()
                return

    # --- outputs -----------------------------------------------------------------------------
    def _write_trajectory(self) -> None:
        st = self.state
        if st.poses:
            self.out.write_trajectory(np.asarray(st.stamps), st.pose_array())

    def _finish(self, dataset: RGBDDataset, gt: np.ndarray, wall: float) -> RunRecord:
        from neslam.slam.outputs import finish_run

        rec = self.record(wall)
        finish_run(rec, self.out, dataset, gt)
        return rec

    def record(self, wall: float) -> RunRecord:
        """The :class:`RunRecord` of the run so far (``wall``: the frame loop's seconds)."""
        mapping: dict = {"final_iters": getattr(self, "_final_mapping_iters", 0)}
        mapper = getattr(self, "mapper", None)
        if mapper is not None:
            mapping.update(rolled_back_calls=mapper.stats.rolled_back,
                           skipped_nonfinite_iters=mapper.stats.skipped_nonfinite)
            ba = mapper.ba
            if ba is not None:
                n = max(ba.updates, 1)
                mapping["bundle_adjustment"] = {
                    "pose_lr": ba.lr, "pose_updates": ba.updates,
                    "mean_shift_cm": 100 * ba.shift_m / n, "mean_shift_deg": ba.shift_deg / n}
        kp = self.front.keypoints if self.front is not None else None
        refined = kp is not None and bool(kp.refinements)
        return RunRecord(
            cfg=self.cfg, state=self.state, field=self.field,
            tracking=self.front.summary() if self.front is not None else {},
            mapping=mapping, timing=self.timings(wall) if mapper is not None else {},
            keypoint_net=kp.net if refined else None,
            keypoint_refinements=len(kp.refinements) if refined else 0,
            resumed_at=getattr(self, "_resumed_at", None),
            started=getattr(self, "_t_begin", None))

    def timings(self, wall: float) -> dict:
        st = self.state
        n = max(len(st.poses), 1)
        peak_mb = peak_rss_mb()
        out = {
            "frames": len(st.poses),
            "wall_s": wall,
            "s_per_frame": wall / n,
            "tracking_ms_per_iter": self.front.tracker.ms_per_iter,
            "tracking_s_per_frame": self.front.tracker.total_seconds / n,
            "mapping_ms_per_iter": self.mapper.stats.ms_per_iter if st.poses else math.nan,
            "mapping_s_per_frame": self.mapper.stats.seconds / n if st.poses else math.nan,
            "mapping_calls": self.mapper.stats.calls if st.poses else 0,
            "final_mapping_s": getattr(self, "_final_mapping_s", 0.0),
            "final_checkpoint_s": getattr(self, "_final_checkpoint_s", 0.0),
            "peak_rss_mb": peak_mb,
            "threads": torch.get_num_threads(),
            "mode": self.cfg.mode,
            "loop_cpu_s": getattr(self, "_loop_cpu_s", math.nan),
            "loop_cores": getattr(self, "_loop_cpu_s", math.nan) / max(wall, 1e-9),
            # seconds per stage: the tracking thread's, and mapping (the mapper thread's in
            # parallel mode, where stages overlap and add up to more than wall_s)
            "stages_s": {**self.stage_s,
                         "mapping": self.mapper.stats.seconds if st.poses else 0.0},
        }
        if self.device.type == "cuda":
            out["peak_cuda_mb"] = torch.cuda.max_memory_allocated(self.device) / 2**20
        return out
