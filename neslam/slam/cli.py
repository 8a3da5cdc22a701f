"""``neslam run DATA``: neural SLAM on an RGB-D sequence, writing a run folder."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("data", nargs="?",
                   help="dataset folder (TUM, Replica/NICE-SLAM or ScanNet layout), or "
                        "realsense://[SERIAL] for a live camera (needs neslam[realsense])")
    p.add_argument("--config", help="YAML config; default: the shipped preset of the dataset kind "
                   "(neslam/configs/slam/<kind>.yaml)")
    p.add_argument("--out", help="run folder (default: runs/slam/<data name>-<time>)")
    p.add_argument("--overwrite", action="store_true",
                   help="clear a non-empty run folder (a neslam one only) first")
    p.add_argument("--resume", metavar="RUN",
                   help="continue the stopped run in folder RUN from its checkpoint (its own "
                        "dataset and config)")
    p.add_argument("--device", help="cpu or cuda (overrides the config)")
    p.add_argument("--seed", type=int, help="seed (overrides the config)")
    from neslam.slam.config import SYSTEMS

    p.add_argument("--system", choices=SYSTEMS,
                   help="which system runs, laid over the dataset kind's preset: 'neslam' (the "
                        "paper's: keypoint tracking, learned depth prior) or 'nice-slam' (random "
                        "pixels, sensor depth); default: the preset's own choice (README)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set mapping.iters=40 (repeatable)")
    p.add_argument("--mapping-only", action="store_true",
                   help="map with ground-truth poses (no tracking)")
    p.add_argument("--max-frames", type=int, help="use only the first N frames")
    p.add_argument("--stride", type=int, default=1, help="use every k-th frame")
    p.add_argument("--resolution", help="WIDTHxHEIGHT to resize frames to, e.g. 320x240")
    p.add_argument("--viewer", action="store_true",
                   help="serve a live web view of the run (camera path, keyframes, current "
                        "frame, map; needs neslam[viewer]) and print its URL")
    p.add_argument("--viewer-port", type=int, default=8080,
                   help="first port the viewer tries (the next free one is taken)")
    p.add_argument("--viewer-wait", action="store_true",
                   help="keep the viewer serving after the run until Ctrl-C")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--sequential", dest="mode", action="store_const", const="sequential",
                      help="track then map each frame in one thread")
    mode.add_argument("--parallel", dest="mode", action="store_const", const="parallel",
                      help="tracking and mapping in two threads on a fixed schedule (the default; "
                           "deterministic too)")


def parse_resolution(text: str | None):
    from neslam.slam.config import size

    return size(text)


def default_config_path(kind: str) -> Path:
    """The shipped preset of a dataset kind (package data: an error if it is missing)."""
    from neslam.resources import config_path

    return config_path("slam", f"{kind}.yaml")


def main(args: argparse.Namespace) -> int:
    from neslam.errors import ConfigError, RunInterrupted

    if args.resume:
        return _resume(args)
    if not args.data:
        raise ConfigError("data", "give a dataset folder, or --resume RUN")
    if args.max_frames is not None and args.max_frames < 1:
        raise ConfigError("max_frames", f"must be >= 1, got {args.max_frames}")
    from neslam.data.realsense import is_realsense

    if is_realsense(args.data):
        return _run_live(args)
    from neslam.slam.system import NeSLAM

    dataset, kind, path, cfg = open_run(args.data, parse_resolution(args.resolution),
                                        args.stride, args.max_frames, args.config,
                                        _overrides(args), args.system)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(args.out) if args.out else (
        Path("runs") / "slam" / f"{Path(args.data).resolve().name}-{stamp}")
    slam = NeSLAM(cfg)  # checks the device before anything is written
    slam.command = getattr(args, "argv", None)
    intr = dataset.intrinsics
    print(f"neslam run: {len(dataset)} frames of {args.data} ({kind}) at {intr.width}x"
          f"{intr.height}, config {path or 'defaults'}, out {out}")
    _attach_viewer(slam, dataset, args)
    try:
        metrics = slam.run(dataset, out, overwrite=args.overwrite)
    except RunInterrupted as e:
        print(f"neslam run: {e}", file=sys.stderr)
        return 130
    finally:
        _close_viewer(slam, args)
    print(json.dumps(summary(metrics), indent=2))
    return 0


def open_run(data, resolution, stride: int = 1, max_frames: int | None = None,
             config=None, overrides: list[str] | None = None, system: str | None = None):
    """The dataset and config ``neslam run`` works on: ``(dataset, kind, config path,
    SLAMConfig)``. The config is the dataset kind's preset unless ``config`` names one; the
    frames are resized to ``resolution (W, H)``, else to the config's ``resolution`` (the TUM
    preset's 320x240), else left at their own size."""
    from neslam.data import open_dataset
    from neslam.slam.config import load_config
    from neslam.slam.system import dataset_kind

    dataset = open_dataset(data, resolution=resolution, stride=stride, max_frames=max_frames)
    kind = dataset_kind(dataset)
    path = config or default_config_path(kind)
    cfg = load_config(path, overrides, system=system)
    if resolution is None and cfg.resolution:
        dataset = open_dataset(data, resolution=parse_resolution(cfg.resolution), stride=stride,
                               max_frames=max_frames)
    return dataset, kind, path, cfg


def _overrides(args: argparse.Namespace) -> list[str]:
    """``--set`` items, then the options that stand for config values."""
    overrides = list(args.overrides)
    if args.device:
        overrides.append(f"device={args.device}")
    if args.seed is not None:
        overrides.append(f"seed={args.seed}")
    if args.mapping_only:
        overrides.append("mapping_only=true")
    if args.mode:
        overrides.append(f"mode={args.mode}")
    return overrides


def _run_live(args: argparse.Namespace) -> int:
    """``neslam run realsense://[SERIAL]``: track a live camera through :class:`neslam.SLAM`
    until Ctrl-C or ``--max-frames``, then save the run folder."""
    from neslam.data.frame import resize_frame
    from neslam.data.realsense import RealSenseSource
    from neslam.errors import ConfigError
    from neslam.logs import progress_bar
    from neslam.slam.config import load_config
    from neslam.slam.stream import SLAM

    if args.mapping_only:
        raise ConfigError("mapping_only", "a live camera has no ground-truth poses to map at")
    resolution = parse_resolution(args.resolution)
    overrides = _overrides(args)
    # a hand-held real camera at 30 fps, like TUM's: its preset, until one is measured here
    path = args.config or default_config_path("tum")
    cfg = load_config(path, overrides, system=args.system)
    resolution = resolution or parse_resolution(cfg.resolution)
    source = RealSenseSource.open(args.data, max_frames=args.max_frames)
    intr = source.intrinsics if resolution is None else source.intrinsics.resize(*resolution)
    out = Path(args.out) if args.out else (
        Path("runs") / "slam" / f"realsense-{time.strftime('%Y%m%d-%H%M%S')}")
    print(f"neslam run: live {args.data} at {intr.width}x{intr.height}, config {path}, "
          f"out {out} (Ctrl-C ends the run)")
    n = 0
    with SLAM(cfg, intr) as slam:
        try:
            for frame in progress_bar(source, desc="neslam run", unit="frame"):
                if resolution is not None:
                    frame = resize_frame(frame, *resolution)
                slam.track(frame.color, frame.depth, frame.timestamp)
                n += 1
        except KeyboardInterrupt:
            print("neslam run: stopped by Ctrl-C", file=sys.stderr)
        finally:
            source.close()
        if n:
            slam.refine_map()  # as `neslam run` does after a dataset's last frame
            slam.save(out)
    print(f"neslam run: {n} frames tracked" + (f", saved to {out}" if n else ""))
    return 0


def _attach_viewer(slam, dataset, args) -> None:
    if not getattr(args, "viewer", False):
        return
    from neslam.slam.viewer import LiveViewer

    slam.viewer = LiveViewer(dataset.intrinsics, args.viewer_port, gt=dataset.gt_poses())


def _close_viewer(slam, args) -> None:
    viewer = slam.viewer
    if viewer is None:
        return
    if getattr(args, "viewer_wait", False):
        print(f"neslam viewer: still at {viewer.view.url}; Ctrl-C to close", flush=True)
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
    viewer.view.close()


def _resume(args: argparse.Namespace) -> int:
    """``neslam run --resume RUN``: reopen the run's frames and continue from its checkpoint."""
    from neslam.errors import NeslamError, OutputError, RunInterrupted
    from neslam.slam.config import SLAMConfig, read_yaml
    from neslam.slam.outputs import RUN_FILE, RunFolder
    from neslam.slam.system import NeSLAM, reopen_dataset

    given = [f"--{k.replace('_', '-')}" for k in ("config", "out", "device", "seed",
                                                   "max_frames", "resolution")
             if getattr(args, k) is not None] + (["--set"] if args.overrides else [])
    if args.data or given or args.overwrite or args.mapping_only or args.mode:
        raise NeslamError("--resume RUN takes the run's own dataset and config; drop "
                          + " ".join(given + (["DATA"] if args.data else [])))
    root = Path(args.resume)
    if not (root / RUN_FILE).is_file():
        raise OutputError(f"no {RUN_FILE}: not a neslam run folder to resume", root)
    info = RunFolder(root).read_status()
    ds = info.get("dataset") or {}
    if not ds.get("root"):
        raise OutputError(f"{RUN_FILE} does not say which dataset the run used", root)
    dataset = reopen_dataset(ds)
    slam = NeSLAM(SLAMConfig.from_saved(read_yaml(root / "config.yaml")))
    slam.command = getattr(args, "argv", None)
    print(f"neslam run: resuming {root} at frame {info.get('frames_done', 0)} of "
          f"{len(dataset)} ({ds['root']})")
    try:
        metrics = slam.run(dataset, root, resume=True)
    except RunInterrupted as e:
        print(f"neslam run: {e}", file=sys.stderr)
        return 130
    print(json.dumps(summary(metrics), indent=2))
    return 0


def summary(metrics: dict) -> dict:
    """The headline numbers of a metrics.json."""
    keep = {}
    tr = metrics.get("trajectory", {})
    for k, v in tr.items():
        if k.endswith(("_cm", "_deg")):
            keep[k] = round(v, 3)
    for part in ("reconstruction", "image"):
        for k, v in metrics.get(part, {}).items():
            if isinstance(v, float):
                keep[k] = round(v, 3)
    t = metrics.get("timing", {})
    for k in ("s_per_frame", "run_s_per_frame", "tracking_ms_per_iter", "mapping_ms_per_iter",
              "peak_rss_mb"):
        if k in t:
            keep[k] = round(t[k], 2)
    keep["tracking_failures"] = metrics.get("tracking", {}).get("failures", 0)
    if metrics.get("errors"):
        keep["errors"] = metrics["errors"]
    return keep
