"""Tracking with dropped frames (the durable-runs issue's target): ATE of `neslam run` on a TUM
sequence against the same sequence with every ``--drop``-th colour frame removed from rgb.txt
(a recorder that lost frames: the motion between the frames left is larger, timestamps stay
true). Each run is its own process; writes ``OUT/results.json`` and ``OUT/results.md`` (means
and spread over seeds).

    .venv/bin/python benchmarks/dropped_frames.py --data ../shared/data/tum_fr1_rpy_200 \\
        --drop 10 --seeds 0 1 --resolution 320x240 --out runs/dropped_frames
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from benchmarks.common import mean_std  # noqa: E402


def drop_frames(src: Path, dst: Path, every: int) -> int:
    """A copy of TUM folder ``src`` at ``dst`` without every ``every``-th line of rgb.txt
    (images and the other lists linked, not copied); returns the frames kept."""
    dst.mkdir(parents=True, exist_ok=True)
    for name in ("rgb", "depth"):
        if not (dst / name).exists():
            (dst / name).symlink_to((src / name).resolve())
    for name in ("depth.txt", "groundtruth.txt"):
        (dst / name).write_text((src / name).read_text())
    kept, n = [], 0
    for line in (src / "rgb.txt").read_text().splitlines():
        if line.startswith("#") or not line.strip():
            kept.append(line)
            continue
        n += 1
        if n % every:
            kept.append(line)
    (dst / "rgb.txt").write_text("\n".join(kept) + "\n")
    return sum(1 for x in kept if x.strip() and not x.startswith("#"))


def run(data: Path, out: Path, seed: int, extra: list[str], reuse: bool = False) -> dict:
    if reuse and (out / "run.json").is_file() and \
            json.loads((out / "run.json").read_text()).get("status") == "finished":
        return json.loads((out / "metrics.json").read_text())
    cmd = [sys.executable, "-m", "neslam.cli", "run", str(data), "--out", str(out), "--overwrite",
           "--seed", str(seed), *extra]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    if proc.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stderr[-2000:]}")
    return json.loads((out / "metrics.json").read_text())


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared/data/tum_fr1_rpy_200")
    ap.add_argument("--drop", type=int, default=10)
    ap.add_argument("--resolution", default="320x240", help="as `neslam run --resolution`")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--out", type=Path, default=Path("runs/dropped_frames"))
    ap.add_argument("--set", action="append", default=[], help="config overrides")
    ap.add_argument("--reuse", action="store_true",
                    help="keep the finished runs already under --out (delete one to redo it)")
    a = ap.parse_args(argv)
    extra = [x for s in a.set for x in ("--set", s)] + ["--resolution", a.resolution]
    thinned = a.out / f"{a.data.name}_drop{a.drop}"
    n_kept = drop_frames(a.data, thinned, a.drop)
    rows = {}
    for name, data in (("full", a.data), (f"every {a.drop}th dropped", thinned)):
        ates = []
        for s in a.seeds:
            m = run(data, a.out / name.replace(" ", "_") / f"seed{s}", s, extra, a.reuse)
            ates.append(m["trajectory"]["ate_rmse_cm"])
            print(f"{name} seed {s}: ATE {ates[-1]:.2f} cm, {m['timing']['frames']} frames",
                  flush=True)
        rows[name] = {"ate_cm": ates, "mean": mean_std(ates)}
    full, thin = rows["full"]["mean"][0], rows[f"every {a.drop}th dropped"]["mean"][0]
    result = {"data": str(a.data), "drop": a.drop, "resolution": a.resolution,
              "frames_kept": n_kept, "seeds": a.seeds, "rows": rows, "ratio": thin / full}
    (a.out / "results.json").write_text(json.dumps(result, indent=2))
    lines = [f"# Dropped frames ({a.data.name} at {a.resolution}, seeds {a.seeds})", "",
             "| frames | ATE cm |", "|---|---|"]
    for name, r in rows.items():
        m, s = r["mean"]
        lines.append(f"| {name} | {m:.2f} ± {s:.2f} |")
    lines += ["", f"ratio dropped / full: {result['ratio']:.2f}"]
    (a.out / "results.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
