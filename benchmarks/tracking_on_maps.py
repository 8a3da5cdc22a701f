"""Tracker settings compared on maps built with ground-truth poses.

A full SLAM run mixes map error, tracking error and optimiser noise; on ``tum_fr1_rpy_200`` it
takes 20 minutes and two seeds differ by 0.5-1 cm ATE. This benchmark isolates the tracker:
it maps the first frames with GT poses (mapping-only), keeps a copy of the map after every
mapping call, and tracks the frames that follow each copy against it, once per tracker variant
and pixel seed, from two start poses:

* ``gt``: the GT pose itself. The error is how far the loss minimum (as 8 Adam steps reach it)
  lies from GT: a biased map or loss shows here, and as a systematic camera-frame shift;
* ``prior``: the preset's motion prior (RGB-D odometry or constant velocity) applied to the
  previous frame's GT pose, as tracking starts in a run. Keypoint variants with
  ``tracking.init_from_keypoints`` start from the keypoint fit instead where the odometry
  failed (or with the velocity prior), as in a run.

Keyframe ICP references (``tracking.icp_keyframes``) are not simulated: here every keyframe
pose would be the GT pose, which no run has.

Printed and written (``results.json``, ``results.md``): per variant and start, the mean
translation / rotation error from GT of the start pose and of the tracked pose, the mean
camera-frame shift and the tracking seconds per frame; ``results.json`` also keeps the rows
behind each mean (frame, seed, errors), so frame ranges (far views, fast turns) can be told
apart.

    .venv/bin/python benchmarks/tracking_on_maps.py ../shared/data/tum_fr1_rpy_200 \\
        --frames 30 --variant random=tracking.selector=random \\
        --variant kp=tracking.selector=keypoints \\
        --variant "kp12=tracking.selector=keypoints,tracking.iters=12"
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from neslam.data import open_dataset  # noqa: E402
from neslam.geometry import pose_distance  # noqa: E402
from neslam.slam.config import load_config  # noqa: E402
from neslam.slam.motion import constant_velocity  # noqa: E402
from neslam.slam.system import NeSLAM, dataset_kind  # noqa: E402
from neslam.slam.tracker import Tracker, TrackTarget  # noqa: E402

DEFAULT_VARIANTS = ["random=tracking.selector=random", "keypoints=tracking.selector=keypoints"]


class SnapshotSLAM(NeSLAM):
    """Mapping-only run that keeps ``(frame index, copy of the field)`` after each mapping call."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.snapshots: list[tuple[int, object]] = []

    def _map(self, kf, first, kfs=None):
        super()._map(kf, first, kfs)
        self.snapshots.append((kf.index, copy.deepcopy(self.field)))


def parse_variant(text: str) -> tuple[str, list[str]]:
    name, _, sets = text.partition("=")
    if not name or not sets:
        raise SystemExit(f"--variant expects NAME=key=value[,key=value...], got '{text}'")
    return name, [s for s in sets.split(",") if s]


def start_poses(cfg, frames, gt, j, odometry) -> dict:
    """Start poses of frame ``j``: GT, and the motion prior from the previous GT pose."""
    T_prev = torch.from_numpy(gt[j - 1])
    cv = constant_velocity(T_prev, torch.from_numpy(gt[j - 2]) if j >= 2 else None)
    prior, ok = cv, False
    if cfg.tracking.motion_prior == "odometry":
        odometry.prev = None
        odometry.remember(frames[j - 1], T_prev)
        prior, ok = odometry.guess(frames[j], cv)
    return {"gt": torch.from_numpy(gt[j]), "prior": prior}, ok


def track_one(system, cfg, field, frames, gt, j, seed, start, odometry, net):
    """Errors of tracking frame ``j`` from ``start`` with config ``cfg`` and pixel ``seed``."""
    from neslam.slam.keypoint_tracking import KeypointFrontend
    from neslam.slam.priors import RandomPixelSelector

    frame = frames[j]
    kf = system._prepare(frame, torch.from_numpy(gt[j]))
    starts, odometry_ok = start_poses(cfg, frames, gt, j, odometry)
    guess = starts[start].float()
    K = frame.intrinsics.matrix_tensor("cpu")
    kps = icp = None
    if cfg.tracking.selector == "keypoints":
        fe = KeypointFrontend.from_config(cfg, net=net)
        prev = system._prepare(frames[j - 1], torch.from_numpy(gt[j - 1]))
        fe.remember(fe.detect(prev.color, prev.depth), prev.pose)
        det = fe.detect(kf.color, kf.depth)
        if start == "prior" and cfg.tracking.init_from_keypoints and not odometry_ok:
            init, _ = fe.initial_guess(det, guess, K)
            guess = init.float() if init is not None else guess
        kps, icp = fe.target_parts(det, j)
    sel = RandomPixelSelector(seed, cfg.tracking.edge)
    tracker = Tracker.from_config(cfg, cfg.tracking.lr, seed)
    target = TrackTarget(kf.color, kf.depth, kf.std, K, kps, icp)
    res = tracker.track(field, target, guess, lambda n: sel(frame, n))
    T_gt = torch.from_numpy(gt[j])
    d0 = pose_distance(T_gt, guess)
    d1 = pose_distance(T_gt, res.pose)
    shift = (torch.linalg.inv(T_gt) @ res.pose.double())[:3, 3]
    return {"frame": j, "seed": seed,
            "start_cm": 100 * d0[0], "start_deg": d0[1], "cm": 100 * d1[0], "deg": d1[1],
            "shift_cm": (100 * shift).tolist(), "ok": res.ok, "seconds": res.seconds}


def summarise(rows: list[dict]) -> dict:
    def mean(key):
        return float(np.mean([r[key] for r in rows]))

    shift = np.array([r["shift_cm"] for r in rows])
    return {"n": len(rows), "start_cm": mean("start_cm"), "start_deg": mean("start_deg"),
            "cm": mean("cm"), "deg": mean("deg"), "shift_mean_cm": shift.mean(0).tolist(),
            "shift_rms_cm": np.sqrt((shift ** 2).mean(0)).tolist(),
            "failed": int(sum(not r["ok"] for r in rows)), "s_per_frame": mean("seconds")}


def main(argv=None) -> int:
    from neslam.nets import KeypointNet
    from neslam.slam.cli import default_config_path, parse_resolution
    from neslam.slam.motion_prior import OdometryPrior

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("data")
    p.add_argument("--config", help="default: configs/slam/<dataset kind>.yaml")
    p.add_argument("--resolution", default="320x240")
    p.add_argument("--frames", type=int, default=30, help="frames mapped with GT poses")
    p.add_argument("--per-map", type=int, default=2,
                   help="frames tracked after each map copy (the next ones)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--starts", nargs="+", default=["gt", "prior"], choices=["gt", "prior"])
    p.add_argument("--variant", action="append", default=[],
                   help="NAME=key=value[,key=value...] (repeatable); default: random, keypoints")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   help="override for the map and every variant")
    p.add_argument("--out", default="runs/bench_tracking_on_maps")
    args = p.parse_args(argv)

    variants = [parse_variant(v) for v in (args.variant or DEFAULT_VARIANTS)]
    n = args.frames + args.per_map
    dataset = open_dataset(args.data, resolution=parse_resolution(args.resolution),
                           max_frames=n)
    path = args.config or default_config_path(dataset_kind(dataset))
    base = args.overrides + ["output.mesh=false", "output.n_renders=0"]
    # sequential: a snapshot after each mapping call, in frame order
    map_cfg = load_config(path, base + ["mapping_only=true", "mode=sequential"])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    system = SnapshotSLAM(map_cfg)
    system.run(dataset, out / "map", overwrite=True)
    map_s = time.perf_counter() - t0
    frames = [dataset[i] for i in range(len(dataset))]
    gt = dataset.gt_poses()
    net = KeypointNet.from_pretrained()
    results: dict = {}
    per_frame: dict = {}  # the rows behind each summary, for errors per frame range
    from tqdm import tqdm

    jobs = [(m, f, j) for m, f in system.snapshots for j in range(m + 1, m + 1 + args.per_map)
            if 1 <= j < len(frames) and np.isfinite(gt[j]).all() and np.isfinite(gt[j - 1]).all()]
    for name, sets in variants:
        cfg = load_config(path, base + sets)
        cfg.validate()
        odometry = OdometryPrior(cfg.tracking.max_translation, cfg.tracking.max_rotation_deg,
                                 cfg.tracking.odometry_points)
        for start in args.starts:
            rows = []
            for _, field, j in tqdm(jobs, desc=f"{name} / {start}", leave=False):
                for seed in args.seeds:
                    rows.append(track_one(system, cfg, field, frames, gt, j, seed, start,
                                          odometry, net))
            results[f"{name} / {start}"] = summarise(rows)
            per_frame[f"{name} / {start}"] = rows
    lines = ["| variant / start | n | start cm / deg | tracked cm / deg | mean shift cm "
             "(cam x, y, z) | rms shift cm | failed | track s/frame |",
             "|---|---|---|---|---|---|---|---|"]
    for key, s in results.items():
        lines.append(f"| {key} | {s['n']} | {s['start_cm']:.3f} / {s['start_deg']:.3f} | "
                     f"{s['cm']:.3f} / {s['deg']:.3f} | "
                     + ", ".join(f"{v:+.2f}" for v in s["shift_mean_cm"]) + " | "
                     + ", ".join(f"{v:.2f}" for v in s["shift_rms_cm"])
                     + f" | {s['failed']} | {s['s_per_frame']:.2f} |")
    head = (f"{args.data}: {args.frames} frames mapped with GT poses ({len(system.snapshots)} "
            f"map copies, {map_s:.0f} s), {len(jobs)} tracked frames x seeds {args.seeds}; "
            f"config {path}, overrides {args.overrides}")
    text = head + "\n\n" + "\n".join(lines) + "\n\nvariants: " + json.dumps(
        dict(variants)) + "\n"
    print(text)
    (out / "results.md").write_text(text)
    (out / "results.json").write_text(json.dumps(
        {"data": str(args.data), "frames": args.frames, "seeds": args.seeds,
         "overrides": args.overrides, "variants": dict(variants), "map_seconds": map_s,
         "results": results, "rows": per_frame}, indent=2))
    return 0 if all(math.isfinite(s["cm"]) for s in results.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
