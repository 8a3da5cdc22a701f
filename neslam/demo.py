"""``neslam demo``: generate a synthetic room, run neural SLAM on it, print its metrics.

Everything the demo needs it makes itself, so it runs on a fresh machine with no data.
``--method odometry`` runs OpenCV's dense RGB-D odometry instead (seconds, not minutes).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="runs/demo", help="output folder (default runs/demo)")
    parser.add_argument("--frames", type=int, default=30, help="synthetic frames (default 30)")
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("--method", choices=["neslam", "odometry"], default="neslam",
                        help="neural SLAM (default) or OpenCV dense RGB-D odometry")


def _run_odometry(dataset, run_dir: Path) -> dict:
    from neslam.baselines import DenseOdometry, run_tracker, save_result
    from neslam.eval.trajectory import evaluate_trajectory

    result = run_tracker(DenseOdometry(), dataset, "odometry")
    save_result(result, run_dir)
    ev = evaluate_trajectory(dataset.timestamps(), dataset.gt_poses(),
                             result.timestamps, result.poses)
    return {"ate_rmse_cm": 100 * ev["ate"]["rmse"], "static_camera_ate_cm":
            100 * ev["static_ate"], "frames_lost": int(sum(result.lost))}


def _headline(m: dict) -> dict:
    """The figures a reader wants first, from the full metrics of a run."""
    if "trajectory" not in m:
        return m
    out = {"ATE RMSE [cm]": m["trajectory"].get("ate_rmse_cm"),
           "static camera ATE [cm]": m["trajectory"].get("static_ate_cm")}
    rec = m.get("reconstruction", {})
    for key, name in (("accuracy_cm", "Acc [cm]"), ("completion_cm", "Comp [cm]"),
                      ("completion_ratio", "Comp-ratio [%]")):
        if key in rec:
            out[name] = rec[key]
    img = m.get("image", {})
    if "depth_l1_cm" in img:  # rendered from the map alone at poses spread over the run
        out["Depth L1 [cm]"] = img["depth_l1_cm"]
        out["PSNR [dB]"] = img.get("psnr_db")
    if "floaters_pct" in m.get("mesh", {}):
        out["mesh floaters [%]"] = m["mesh"]["floaters_pct"]
    if "timing" in m:
        out["s / frame"] = m["timing"].get("run_s_per_frame", m["timing"].get("s_per_frame"))
    return out


def main(args: argparse.Namespace) -> int:
    from neslam.data import open_dataset
    from neslam.data.synth import generate

    out = Path(args.out)
    data_dir = out / "scene"
    t0 = time.perf_counter()
    if not (data_dir / "rgb.txt").is_file():
        generate(data_dir, n_frames=args.frames, width=args.width, height=args.height,
                 seed=args.seed, noise="default", overwrite=True)
    print(f"synthetic room: {data_dir} ({time.perf_counter() - t0:.1f} s)")
    dataset = open_dataset(data_dir, max_frames=args.frames)

    run_dir = out / args.method
    if args.method == "neslam":
        from neslam.slam import NeSLAM, SLAMConfig

        cfg = SLAMConfig.from_yaml_preset("synthetic", [f"seed={args.seed}"])
        metrics = NeSLAM(cfg, device=args.device).run(dataset, run_dir, overwrite=True)
    else:
        metrics = _run_odometry(dataset, run_dir)

    print(json.dumps(_headline(metrics), indent=2, default=float))
    what = ("trajectory, mesh, renders, metrics.json, report.html" if args.method == "neslam"
            else "trajectory, metrics.json")
    print(f"outputs ({what}) in {run_dir}")
    return 0
