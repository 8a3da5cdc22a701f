"""Speed of the whole system (the speed issue's table): seconds per frame of `neslam run`.

For each dataset, mode (sequential / parallel) and seed, `neslam run` runs as its own process
and is timed from outside (start-up, frame loop and finish: what a user waits for). Its
metrics.json gives the per-stage breakdown (load, prior, detection, odometry guess, tracking,
mapping, refinement, waiting for the map, the final mapping pass, finish parts, start-up),
the cores the frame loop kept busy (its CPU time over its wall time), ATE, map figures and
peak RSS. OpenCV RGB-D odometry runs on the same frames in the same invocation, so the ratio
against it is measured on the same machine in the same state. Writes ``OUT/results.json`` and
``OUT/results.md`` (means and spread over seeds).

    .venv/bin/python benchmarks/speed.py --synth 100 --data ../shared/data/tum_fr1_rpy_200 \\
        --modes sequential parallel --seeds 0 1 2 --out runs/speed

Run it alone on the machine: a second job on two cores halves every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

STAGES = ("load", "prior", "detection", "odometry", "tracking", "mapping", "refinement",
          "prior_online", "wait_for_map")
FIGURES = [  # (key, label, format)
    ("process_s_per_frame", "s/frame (whole process)", "{:.2f}"),
    ("loop_s_per_frame", "s/frame (frame loop)", "{:.2f}"),
    ("x_odometry", "x OpenCV odometry", "{:.0f}"),
    ("loop_cores", "cores busy (frame loop)", "{:.2f}"),
    ("ate_rmse_cm", "ATE cm", "{:.2f}"),
    ("depth_l1_cm", "Depth L1 cm", "{:.2f}"),
    ("psnr_db", "PSNR dB", "{:.2f}"),
    ("peak_rss_mb", "peak RSS MB", "{:.0f}"),
]


def odometry_s_per_frame(data: Path, resolution: str, max_frames: int | None,
                         repeats: int = 3) -> float:
    """Seconds per frame of OpenCV RGB-D odometry (frame loading excluded): the fastest of
    ``repeats`` passes, as its first pass runs up to 1.7x slower (measured)."""
    from neslam.baselines.common import run_tracker
    from neslam.data import open_dataset
    from neslam.odometry import DenseOdometry
    from neslam.slam.cli import parse_resolution

    ds = open_dataset(data, resolution=parse_resolution(resolution), max_frames=max_frames)
    return min(float(np.mean(run_tracker(DenseOdometry(), ds, "odometry",
                                         progress=False).frame_times))
               for _ in range(repeats))


def run_once(data: Path, out: Path, mode: str, seed: int, resolution: str,
             max_frames: int | None, device: str, sets: list[str], reuse: bool) -> dict:
    """One `neslam run` process; its metrics.json with the outside wall time added."""
    if reuse and (out / "metrics.json").is_file():
        return json.loads((out / "metrics.json").read_text())
    cmd = [sys.executable, "-m", "neslam.cli", "run", str(data), "--out", str(out), "--overwrite",
           "--seed", str(seed), f"--{mode}", "--resolution", resolution, "--device", device]
    if max_frames:
        cmd += ["--max-frames", str(max_frames)]
    for s in sets:
        cmd += ["--set", s]
    t = time.perf_counter()
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stderr[-2000:]}")
    m = json.loads((out / "metrics.json").read_text())
    m["timing"]["outside_wall_s"] = wall
    (out / "metrics.json").write_text(json.dumps(m, indent=2))
    return m


def figures(m: dict, odo: float) -> dict:
    """The table's figures and the per-frame stage breakdown of one run's metrics."""
    t = m["timing"]
    n = max(t["frames"], 1)
    whole = t.get("outside_wall_s", t.get("process_s", t.get("run_s", np.nan)))
    stages = {k: v / n for k, v in t.get("stages_s", {}).items()}
    stages["final mapping"] = t.get("final_mapping_s", 0.0) / n
    stages["finish"] = t.get("finish_s", 0.0) / n
    stages["start-up"] = (whole - t.get("run_s", whole)) / n
    img = m.get("image", {})
    return {
        "process_s_per_frame": whole / n,
        "loop_s_per_frame": t["s_per_frame"],
        "x_odometry": (whole / n) / odo if odo > 0 else np.nan,
        "loop_cores": t.get("loop_cores", np.nan),
        "ate_rmse_cm": m.get("trajectory", {}).get("ate_rmse_cm", np.nan),
        "depth_l1_cm": img.get("depth_l1_cm", np.nan),
        "psnr_db": img.get("psnr_db", np.nan),
        "peak_rss_mb": t.get("peak_rss_mb", np.nan),
        "stages_s_per_frame": stages,
        "finish_parts_s": t.get("finish_parts_s", {}),
    }


def summarise(rows: list[dict]) -> dict:
    """Means and spreads over seeds of the figures and stages of one (dataset, mode)."""
    from benchmarks.common import mean_std

    out = {k: mean_std([r[k] for r in rows]) for k, _, _ in FIGURES}
    names = sorted({s for r in rows for s in r["stages_s_per_frame"]})
    out["stages_s_per_frame"] = {s: mean_std([r["stages_s_per_frame"].get(s, 0.0)
                                              for r in rows])[0] for s in names}
    return out


def fmt(ms: tuple[float, float], f: str) -> str:
    m, s = ms
    if not np.isfinite(m):
        return "-"
    return f.format(m) + (f" ± {f.format(s)}" if s > 0 else "")


def write_markdown(path: Path, results: dict, meta: dict) -> None:
    lines = [f"# Speed ({meta['resolution']}, {meta['device']}, seeds {meta['seeds']}, "
             f"{meta['cpus']} CPUs)", "",
             "Whole process = start-up, frame loop and finish, divided by frames; "
             "mean ± std over seeds.", ""]
    head = ["dataset", "mode", "frames", "OpenCV odometry s/frame"] + [lb for _, lb, _ in FIGURES]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for ds, per in results.items():
        for mode, r in per["modes"].items():
            cells = [ds, mode, str(per["frames"]), f"{per['odometry_s_per_frame']:.3f}"]
            cells += [fmt(r["summary"][k], f) for k, _, f in FIGURES]
            lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Per-stage seconds per frame (mean over seeds; parallel mode's mapping runs "
              "beside the tracking thread, so its stages add up to more than the loop):", ""]
    names = [s for s in (*STAGES, "final mapping", "finish", "start-up")]
    lines += ["| dataset | mode | " + " | ".join(names) + " |", "|" + "---|" * (len(names) + 2)]
    for ds, per in results.items():
        for mode, r in per["modes"].items():
            st = r["summary"]["stages_s_per_frame"]
            lines.append(f"| {ds} | {mode} | " + " | ".join(
                f"{st[s]:.3f}" if s in st else "-" for s in names) + " |")
    path.write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", nargs="*", default=[], help="dataset folders")
    p.add_argument("--synth", type=int, default=0,
                   help="also generate and run a synthetic room of this many frames")
    p.add_argument("--modes", nargs="+", default=["sequential", "parallel"],
                   choices=["sequential", "parallel"])
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--resolution", default="320x240")
    p.add_argument("--device", default="cpu")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override passed to every run")
    p.add_argument("--out", default="runs/speed")
    p.add_argument("--reuse", action="store_true", help="keep finished runs in OUT")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    datasets = [Path(d) for d in args.data]
    if args.synth:
        from benchmarks.common import synthetic_room

        datasets.insert(0, synthetic_room(out, args.synth))
    meta = {"resolution": args.resolution, "device": args.device, "seeds": args.seeds,
            "cpus": os.cpu_count(), "sets": args.set, "max_frames": args.max_frames}
    results: dict = {}
    for data in datasets:
        odo = odometry_s_per_frame(data, args.resolution, args.max_frames)
        per = {"odometry_s_per_frame": odo, "modes": {}}
        for mode in args.modes:
            rows = []
            for seed in args.seeds:
                m = run_once(data, out / data.name / mode / f"seed{seed}", mode, seed,
                             args.resolution, args.max_frames, args.device, args.set,
                             args.reuse)
                per["frames"] = m["timing"]["frames"]
                rows.append(figures(m, odo))
                r = rows[-1]
                print(f"{data.name} {mode} seed {seed}: {r['process_s_per_frame']:.2f} s/frame "
                      f"whole process ({r['x_odometry']:.0f}x odometry), ATE "
                      f"{r['ate_rmse_cm']:.2f} cm", flush=True)
            per["modes"][mode] = {"runs": rows, "summary": summarise(rows)}
        results[data.name] = per
        (out / "results.json").write_text(json.dumps({"meta": meta, "results": results},
                                                     indent=2))
        write_markdown(out / "results.md", results, meta)
    print((out / "results.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
