"""Benchmark of the neural SLAM system against the targets of issue 3.

Runs NeSLAM (tracking + mapping) and mapping-only (GT poses) on

* a generated synthetic room (100 frames, 320x240, default noise), and
* ``tum_fr1_rpy_200`` (shared data, resized to 320x240),

then writes ``runs/bench_slam/results.json`` and ``results.md`` (one row per run, targets
marked) and prints the table. Each run folder (trajectory, mesh, renders, metrics.json) is kept
under ``runs/bench_slam/<run>/``.

    .venv/bin/python benchmarks/slam_benchmark.py                 # everything
    .venv/bin/python benchmarks/slam_benchmark.py --only synth --frames 30 --set mapping.iters=10
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

# (metric path, target, "<=" or ">=") per dataset, from the issue
TARGETS = {
    "synth": [
        (("trajectory", "ate_rmse_cm"), 2.0, "<="),
        (("reconstruction", "accuracy_cm"), 3.0, "<="),
        (("reconstruction", "completion_cm"), 3.0, "<="),
        (("reconstruction", "completion_ratio"), 90.0, ">="),
        (("image", "depth_l1_cm"), 3.0, "<="),
        (("image", "psnr_db"), 24.0, ">="),
        (("timing", "s_per_frame"), 3.0, "<="),
    ],
    "tum": [
        (("trajectory", "ate_rmse_cm"), 3.0, "<="),
        (("trajectory", "rpe30_rot_rmse_deg"), 2.3, "<="),
        (("timing", "s_per_frame"), 3.0, "<="),
    ],
}
COLUMNS = [
    ("ATE cm", ("trajectory", "ate_rmse_cm")),
    ("RPE30 rot deg", ("trajectory", "rpe30_rot_rmse_deg")),
    ("RPE30 trans cm", ("trajectory", "rpe30_trans_rmse_cm")),
    ("RPE30 rot deg, all pairs", ("trajectory", "rpe30_all_pairs_rot_rmse_deg")),
    ("static ATE cm", ("trajectory", "static_ate_cm")),
    ("Acc cm", ("reconstruction", "accuracy_cm")),
    ("Comp cm", ("reconstruction", "completion_cm")),
    ("Comp %", ("reconstruction", "completion_ratio")),
    ("Depth L1 cm", ("image", "depth_l1_cm")),
    ("PSNR dB", ("image", "psnr_db")),
    ("s/frame", ("timing", "s_per_frame")),
    ("track ms/it", ("timing", "tracking_ms_per_iter")),
    ("map ms/it", ("timing", "mapping_ms_per_iter")),
    ("peak MB", ("timing", "peak_rss_mb")),
    ("track fails", ("tracking", "failures")),
]


def get(d: dict, path):
    for k in path:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def check_targets(kind: str, metrics: dict, mapping_only: bool) -> list[str]:
    out = []
    for path, target, op in TARGETS[kind]:
        if mapping_only and path[0] == "trajectory":
            continue
        v = get(metrics, path)
        if v is None:
            out.append(f"{path[-1]}: missing")
            continue
        ok = v <= target if op == "<=" else v >= target
        out.append(f"{path[-1]} {v:.3g} {op} {target}: {'PASS' if ok else 'MISS'}")
    return out


def synthetic_data(root: Path, frames: int) -> Path:
    from neslam.data.synth import generate

    path = root / "data" / f"room{frames}"
    if not (path / "groundtruth.txt").is_file():
        generate(path, n_frames=frames, width=320, height=240, seed=0, noise="default",
                 overwrite=True)
    return path


def run_one(name: str, data: Path, kind: str, mapping_only: bool, args) -> dict:
    from neslam.data import open_dataset
    from neslam.slam import NeSLAM, load_config
    from neslam.slam.cli import default_config_path

    ds = open_dataset(data, resolution=(320, 240), max_frames=args.frames)
    overrides = list(args.set) + [f"mode={args.mode}"]
    if mapping_only:
        overrides.append("mapping_only=true")
    cfg = load_config(default_config_path("synthetic" if kind == "synth" else "tum"), overrides)
    t0 = time.perf_counter()
    metrics = NeSLAM(cfg).run(ds, args.out / name, overwrite=True)
    metrics["bench_wall_s"] = time.perf_counter() - t0
    metrics["targets"] = check_targets(kind, metrics, mapping_only)
    return metrics


def table(results: dict) -> str:
    head = "| run | " + " | ".join(c for c, _ in COLUMNS) + " |"
    lines = [head, "|" + "---|" * (len(COLUMNS) + 1)]
    for name, m in results.items():
        cells = []
        for _, path in COLUMNS:
            v = get(m, path)
            cells.append("-" if v is None else (f"{v:.3g}" if isinstance(v, float) else str(v)))
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=REPO / "runs" / "bench_slam")
    p.add_argument("--only", choices=["synth", "tum"], action="append",
                   help="run only these datasets (repeatable)")
    p.add_argument("--no-mapping-only", action="store_true", help="skip the GT-pose runs")
    p.add_argument("--no-slam", action="store_true", help="only the GT-pose (mapping-only) runs")
    p.add_argument("--frames", type=int, default=None, help="max frames per dataset")
    p.add_argument("--synth-frames", type=int, default=100)
    p.add_argument("--tum", type=Path, default=REPO.parent / "shared" / "data" / "tum_fr1_rpy_200")
    p.add_argument("--mode", choices=["sequential", "parallel"], default="sequential")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    kinds = args.only or ["synth", "tum"]
    jobs = []
    for kind in kinds:
        if kind == "synth":
            data = synthetic_data(args.out, args.synth_frames)
        else:
            if not (args.tum / "rgb.txt").is_file():
                print(f"skipping TUM: {args.tum} not found")
                continue
            data = args.tum
        if not args.no_slam:
            jobs.append((f"{kind}-slam", data, kind, False))
        if not args.no_mapping_only:
            jobs.append((f"{kind}-mapping-only", data, kind, True))
    results_path = args.out / "results.json"
    results = json.loads(results_path.read_text()) if results_path.is_file() else {}
    for name, data, kind, mo in jobs:
        print(f"== {name}: {data}")
        m = run_one(name, data, kind, mo, args)
        m["machine"] = {"cpus": os.cpu_count(), "platform": platform.platform(),
                        "load_avg_1m_at_end": os.getloadavg()[0]}
        results[name] = {k: m.get(k) for k in ("trajectory", "reconstruction", "image",
                                                "timing", "tracking", "mapping", "targets",
                                                "errors", "machine", "bench_wall_s")}
        for line in m["targets"]:
            print("   ", line)
        results_path.write_text(json.dumps(results, indent=2, default=str))
    md = table(results)
    (args.out / "results.md").write_text(md + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
