"""``neslam eval traj GT EST`` and ``neslam eval mesh GT REC``: the file I/O around the metrics.

Each prints a table and, with ``--json OUT``, writes the numbers atomically (a temp file
renamed into place) so a crash never leaves a half-written result.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from neslam.data.trajectory import read_tum_trajectory
from neslam.errors import ConfigError, DataError
from neslam.eval.reconstruction import load_mesh, mesh_metrics
from neslam.eval.trajectory import ALIGNMENTS, STAT_KEYS, evaluate_trajectory
from neslam.io_utils import write_json_atomic


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="eval_command", required=True)
    t = sub.add_parser("traj", help="ATE / RPE of an estimated TUM trajectory against GT")
    t.add_argument("gt", type=Path, help="ground-truth trajectory (TUM format)")
    t.add_argument("est", type=Path, help="estimated trajectory (TUM format)")
    t.add_argument("--align", choices=ALIGNMENTS, default="se3",
                   help="Umeyama alignment: se3 (RGB-D), sim3 (monocular) or none")
    t.add_argument("--max-dt", type=float, default=0.02,
                   help="max timestamp difference for association (s)")
    t.add_argument("--rpe-delta", type=float, default=1, help="RPE pair spacing")
    t.add_argument("--rpe-unit", choices=("frames", "seconds"), default="frames")
    t.add_argument("--json", type=Path, default=None, help="write the results here")
    t.add_argument("--plot", type=Path, default=None, metavar="PNG",
                   help="plot the aligned estimate against GT (top / side views, ATE over "
                        "time) into this PNG")
    m = sub.add_parser("mesh", help="accuracy / completion of a reconstructed mesh")
    m.add_argument("gt", type=Path, help="ground-truth mesh")
    m.add_argument("rec", type=Path, help="reconstructed mesh")
    m.add_argument("--n-points", type=int, default=200_000, help="samples per mesh")
    m.add_argument("--threshold", type=float, default=0.05,
                   help="completion-ratio distance threshold (m)")
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--json", type=Path, default=None, help="write the results here")


def _row(name: str, value: float, unit: str) -> str:
    return f"  {name:<22s}{value:>12.6f} {unit}"


def format_traj(res: dict) -> str:
    lines = [f"matched {res['n_matched']} of {res['n_est']} estimated poses "
             f"({res['n_gt']} GT), align {res['align']}, scale {res['scale']:.6f}",
             "ATE (m)"]
    lines += [_row(k, res["ate"][k], "m") for k in STAT_KEYS]
    if res["rpe"] is not None:
        r = res["rpe"]
        lines.append(f"RPE (delta {r['delta']:g} {r['unit']}, {r['n']} pairs)")
        lines += [_row(f"trans {k}", r[f"trans_{k}"], "m") for k in STAT_KEYS]
        lines += [_row(f"rot {k}", r[f"rot_{k}"], "deg") for k in STAT_KEYS]
    else:
        lines.append("RPE: too few poses for this delta")
    lines.append(_row("static-camera ATE", res["static_ate"], "m"))
    if res["nothing_tracked"]:
        lines.append("WARNING: ATE is within 10% of a camera that never moved: "
                     "nothing was tracked")
    return "\n".join(lines)


def format_mesh(res: dict) -> str:
    return "\n".join([
        f"mesh metrics ({res['n_gt']} GT / {res['n_rec']} reconstruction samples)",
        _row("accuracy", res["accuracy_cm"], "cm"),
        _row("completion", res["completion_cm"], "cm"),
        _row("completion ratio", res["completion_ratio"], "%"),
    ])


def run_traj(args) -> dict:
    if not (math.isfinite(args.max_dt) and args.max_dt >= 0):
        raise ConfigError("--max-dt", f"must be a finite value >= 0, got {args.max_dt}")
    frames = args.rpe_unit == "frames"
    if not (args.rpe_delta > 0 and math.isfinite(args.rpe_delta)) or (
            frames and args.rpe_delta != int(args.rpe_delta)):
        raise ConfigError("--rpe-delta", f"must be a positive {'integer' if frames else 'number'}"
                                         f", got {args.rpe_delta}")
    gt_t, gt_p = read_tum_trajectory(args.gt)
    est_t, est_p = read_tum_trajectory(args.est)
    try:
        res = evaluate_trajectory(gt_t, gt_p, est_t, est_p, align=args.align,
                                  max_dt=args.max_dt, rpe_delta=args.rpe_delta,
                                  rpe_unit=args.rpe_unit)
    except DataError as e:
        raise DataError(f"{e} (against GT {args.gt})", args.est) from None
    res["gt_file"], res["est_file"] = str(args.gt), str(args.est)
    if getattr(args, "plot", None) is not None:
        from neslam.eval.plots import write_trajectory_plot
        from neslam.eval.trajectory import associate

        keep = np.isfinite(gt_p.reshape(len(gt_p), -1)).all(axis=1)
        i_gt, i_est = associate(gt_t[keep], est_t, args.max_dt)
        write_trajectory_plot(args.plot, res, gt_p[keep][i_gt], est_p[i_est], est_t[i_est])
        res["plot"] = str(args.plot)
    return res


def run_mesh(args) -> dict:
    if args.n_points < 1:
        raise ConfigError("--n-points", f"must be >= 1, got {args.n_points}")
    if not (args.threshold > 0 and math.isfinite(args.threshold)):
        raise ConfigError("--threshold", f"must be a finite distance > 0 (m), got {args.threshold}")
    gt = load_mesh(args.gt)
    rec = load_mesh(args.rec)
    res = mesh_metrics(gt, rec, n_points=args.n_points, threshold=args.threshold,
                       seed=args.seed)
    res.update(gt_file=str(args.gt), rec_file=str(args.rec), threshold_m=args.threshold)
    return res


def main(args) -> int:
    if args.eval_command == "traj":
        res = run_traj(args)
        text = format_traj(res)
    else:
        res = run_mesh(args)
        text = format_mesh(res)
    if args.json is not None:
        write_json_atomic(args.json, res)
    print(text)
    return 0
