"""Field queries with the fused C kernels against PyTorch ops (``field.kernel`` auto / torch).

Times the four query shapes of a run, each in rounds that alternate the two kernels (so both
see the machine in the same state), and checks that they agree. Writes ``OUT/results.json``
and ``OUT/results.md``.

    .venv/bin/python benchmarks/field_kernels.py --out runs/field_kernels

Run it alone on the machine.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

# (name, points, gradients): one mapping step's decode, one tracking step's (frozen map,
# gradient to the points), and render / mesh blocks without gradients
CASES = [("mapping step, colour stage", 24576, "map"), ("tracking step, frozen map", 9216,
                                                       "track"),
         ("no gradient, fine SDF", 65536, "fine"), ("no gradient, colour", 65536, "color")]


def make_fields(seed: int):
    from neslam.field import FieldConfig, NeuralField

    g = torch.Generator().manual_seed(seed)
    pts = torch.rand(20000, 3, generator=g) * 4
    fast = NeuralField.from_points(pts, FieldConfig(seed=seed))
    ref = NeuralField.from_points(pts, FieldConfig(seed=seed, kernel="torch"))
    ref.load_state_dict(fast.state_dict())
    return fast, ref


def run_case(field, n: int, kind: str, x: torch.Tensor):
    if kind == "fine":
        with torch.no_grad():
            return field.query(x, "fine", coarse=False)["sdf"]
    if kind == "color":
        with torch.no_grad():
            return field.query(x, "color")["color"]
    if kind == "track":
        x = x.clone().requires_grad_(True)
        with field.frozen():
            q = field.query(x, "color")
            (q["sdf"].sum() + q["sdf_coarse"].sum() + q["color"].sum()).backward()
        return x.grad
    field.zero_grad(set_to_none=True)
    q = field.query(x, "color")
    (q["sdf"].abs().mean() + q["color"].mean()).backward()
    return field.grids["fine"].feat.grad


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/field_kernels")
    args = p.parse_args(argv)
    from neslam.field import fused

    if fused.library() is None:
        print("the fused kernels did not compile here: nothing to compare")
        return 1
    torch.set_num_threads(1)
    fast, ref = make_fields(args.seed)
    rows = []
    for name, n, kind in CASES:
        x = torch.rand(n, 3, generator=torch.Generator().manual_seed(args.seed + 1)) * 4
        a, b = run_case(fast, n, kind, x), run_case(ref, n, kind, x)  # warm-up, and agreement
        err = float((a - b).abs().max() / b.abs().max().clamp_min(1e-12))
        times = {"auto": [], "torch": []}
        for _ in range(args.rounds):
            for label, f in (("torch", ref), ("auto", fast)):
                t = time.perf_counter()
                run_case(f, n, kind, x)
                times[label].append(1000 * (time.perf_counter() - t))
        row = {"case": name, "points": n, "torch_ms": float(np.median(times["torch"])),
               "fused_ms": float(np.median(times["auto"])), "max_rel_diff": err}
        row["speed_up"] = row["torch_ms"] / row["fused_ms"]
        rows.append(row)
        print(f"{name} ({n} points): PyTorch {row['torch_ms']:.1f} ms, fused "
              f"{row['fused_ms']:.1f} ms ({row['speed_up']:.2f}x), max relative difference "
              f"{err:.1e}", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps({"rounds": args.rounds, "rows": rows},
                                                 indent=2))
    lines = [f"# Field kernels (median of {args.rounds} alternating rounds, 1 thread)", "",
             "| query | points | PyTorch ms | fused ms | speed-up | max rel. difference |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {r['case']} | {r['points']} | {r['torch_ms']:.1f} | {r['fused_ms']:.1f} | "
              f"{r['speed_up']:.2f}x | {r['max_rel_diff']:.1e} |" for r in rows]
    (out / "results.md").write_text("\n".join(lines) + "\n")
    print((out / "results.md").read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
