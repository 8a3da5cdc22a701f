"""``neslam baseline NAME DATA --out DIR``: one classical method on one sequence.

Writes ``trajectory.txt`` (TUM) and ``stats.json`` (frames lost, timings, and ATE / RPE when
the sequence has ground truth); ``tsdf`` writes ``mesh.ply`` (and Acc / Comp when the folder
has a ``mesh.ply`` ground truth). It lives in the bench, whose method runners and scorers it
runs one at a time, so that the baselines themselves import nothing above them.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from neslam.errors import ConfigError, DataError

NAMES = ("orb", "odometry", "colmap", "tsdf")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", choices=NAMES, help="which baseline")
    p.add_argument("data", help="RGB-D sequence folder (TUM / Replica / ScanNet layout)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--resolution", help="WxH to resize frames to, e.g. 320x240")
    p.add_argument("--stride", type=int, default=1)
    p.add_argument("--max-frames", type=int)
    p.add_argument("--poses", default="gt",
                   help="tsdf: 'gt' or a TUM trajectory file to fuse at (default gt)")
    p.add_argument("--no-anchor", action="store_true",
                   help="tsdf: fuse at the trajectory as given, without moving its first pose "
                        "onto the ground truth")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="baseline option, e.g. --set mode=keyframe (repeatable)")


def parse_sets(items: list[str]) -> dict:
    import yaml

    out = {}
    for item in items:
        if "=" not in item:
            raise ConfigError("--set", f"expected KEY=VALUE, got '{item}'")
        k, v = item.split("=", 1)
        out[k.strip()] = yaml.safe_load(v)
    return out


def parse_resolution(s: str | None):
    if s is None:
        return None
    try:
        w, h = (int(x) for x in s.lower().split("x"))
    except ValueError:
        raise ConfigError("--resolution", f"expected WxH like 320x240, got '{s}'") from None
    return w, h


def _poses_for(dataset, spec: str, anchor: bool = True) -> np.ndarray:
    if spec == "gt":
        return dataset.gt_poses()
    from neslam.baselines.common import TrackResult
    from neslam.bench.methods import align_to_gt
    from neslam.data.trajectory import read_tum_trajectory
    from neslam.eval.trajectory import associate

    stamps, poses = read_tum_trajectory(spec)
    out = np.full((len(dataset), 4, 4), np.nan)
    i_ds, i_tr = associate(dataset.timestamps(), stamps)
    if len(i_ds) == 0:
        raise DataError("no pose within 0.02 s of a frame of the dataset", spec)
    # a tracker's trajectory starts at the identity: anchor it on the GT of its first frame
    # (when there is GT) so the mesh can be compared with the GT mesh
    track = TrackResult("poses", stamps[i_tr], poses[i_tr], np.zeros(len(i_tr), bool),
                        np.zeros(len(i_tr)), i_ds)
    out[i_ds] = align_to_gt(track, dataset) if anchor else poses[i_tr]
    return out


def main(args) -> int:
    from neslam.bench.methods import Context, build_config
    from neslam.bench.suite import score_mesh, score_track
    from neslam.data import open_dataset
    from neslam.io_utils import write_json_atomic

    opts = parse_sets(args.set)
    dataset = open_dataset(args.data, resolution=parse_resolution(args.resolution),
                           stride=args.stride, max_frames=args.max_frames)
    out = Path(args.out)
    progress = not getattr(args, "quiet", 0)
    stats: dict = {"method": args.name, "data": str(args.data), "frames": len(dataset)}
    if args.name == "tsdf":
        from neslam.baselines.tsdf import TSDFConfig, fuse_dataset, write_mesh_ply

        cfg = build_config(TSDFConfig, opts, "--set")
        poses = _poses_for(dataset, args.poses, anchor=not args.no_anchor)
        vol = fuse_dataset(dataset, poses, cfg, progress=progress)
        mesh = vol.mesh()
        write_mesh_ply(out / "mesh.ply", *mesh)
        row = {"notes": []}
        from neslam.bench.config import BenchConfig

        score_mesh(row, mesh, Path(args.data), dataset, BenchConfig([], []))
        stats.update({k: v for k, v in row.items() if k != "notes"}, notes=row["notes"])
        write_json_atomic(out / "stats.json", stats)
        print(f"wrote {out / 'mesh.ply'}; " + ", ".join(
            f"{k} {row[k]:.2f}" for k in ("acc_cm", "comp_cm", "comp_ratio") if k in row))
        return 0

    from types import SimpleNamespace

    from neslam.bench.config import BenchConfig
    from neslam.bench.methods import RUNNERS

    spec = SimpleNamespace(name=args.name, options=opts)
    ctx = Context(out_dir=out, tracks={}, progress=progress)
    res = RUNNERS[args.name](dataset, spec, ctx).track
    row: dict = {"notes": []}
    if res.extra.get("failed"):
        print(f"{args.name}: failed: {res.extra['failed']}")
    else:
        score_track(row, {}, res, dataset, BenchConfig([], []))
    stats.update(res.summary())
    stats.update({k: v for k, v in row.items() if k != "notes"})
    write_json_atomic(out / "stats.json", stats)
    msg = f"{args.name}: {len(res.poses)} poses, {res.frames_lost} frames lost"
    if "ate_rmse_cm" in row:
        msg += f", ATE RMSE {row['ate_rmse_cm']:.2f} cm"
    print(msg + f"; wrote {out}")
    return 0
