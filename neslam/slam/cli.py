"""``neslam run DATA``: neural SLAM on an RGB-D sequence, writing a run folder."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("data", help="dataset folder (TUM, Replica/NICE-SLAM or ScanNet layout)")
    p.add_argument("--config", help="YAML config; default: the shipped preset of the dataset kind "
                   "(neslam/configs/slam/<kind>.yaml)")
    p.add_argument("--out", help="run folder (default: runs/slam/<data name>-<time>)")
    p.add_argument("--device", help="cpu or cuda (overrides the config)")
    p.add_argument("--seed", type=int, help="seed (overrides the config)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set mapping.iters=40 (repeatable)")
    p.add_argument("--mapping-only", action="store_true",
                   help="map with ground-truth poses (no tracking)")
    p.add_argument("--max-frames", type=int, help="use only the first N frames")
    p.add_argument("--stride", type=int, default=1, help="use every k-th frame")
    p.add_argument("--resolution", help="WIDTHxHEIGHT to resize frames to, e.g. 320x240")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--sequential", dest="mode", action="store_const", const="sequential",
                      help="track then map each frame in one thread")
    mode.add_argument("--parallel", dest="mode", action="store_const", const="parallel",
                      help="tracking and mapping in two threads on a fixed schedule (the default; "
                           "deterministic too)")


def parse_resolution(text: str | None):
    from neslam.errors import ConfigError

    if not text:
        return None
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError("resolution", f"expected WIDTHxHEIGHT, got '{text}'") from None
    if w <= 0 or h <= 0:
        raise ConfigError("resolution", f"must be positive, got '{text}'")
    return w, h


def default_config_path(kind: str) -> Path:
    """The shipped preset of a dataset kind (package data: an error if it is missing)."""
    from neslam.resources import config_path

    return config_path("slam", f"{kind}.yaml")


def main(args: argparse.Namespace) -> int:
    from neslam.data import open_dataset
    from neslam.errors import ConfigError
    from neslam.slam.config import load_config
    from neslam.slam.system import NeSLAM, dataset_kind

    if args.max_frames is not None and args.max_frames < 1:
        raise ConfigError("max_frames", f"must be >= 1, got {args.max_frames}")
    resolution = parse_resolution(args.resolution)
    overrides = list(args.overrides)
    if args.device:
        overrides.append(f"device={args.device}")
    if args.seed is not None:
        overrides.append(f"seed={args.seed}")
    if args.mapping_only:
        overrides.append("mapping_only=true")
    if args.mode:
        overrides.append(f"mode={args.mode}")
    dataset = open_dataset(args.data, resolution=resolution, stride=args.stride,
                           max_frames=args.max_frames)
    kind = dataset_kind(dataset)
    path = args.config or default_config_path(kind)
    cfg = load_config(path, overrides)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(args.out) if args.out else (
        Path("runs") / "slam" / f"{Path(args.data).resolve().name}-{stamp}")
    print(f"neslam run: {len(dataset)} frames of {args.data} ({kind}), config "
          f"{path or 'defaults'}, out {out}")
    metrics = NeSLAM(cfg).run(dataset, out)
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
