"""Where a finished run's honest Depth L1 comes from.

Re-renders the run's evaluation views exactly as the finish does (the field alone,
coarse-to-fine, ``output.eval_*``; :class:`neslam.slam.map_eval.MapEvaluator`) and splits the
per-pixel error against the reference depth:

* by the reference depth: one-metre bands up to ``render.far``, and the pixels beyond it,
  which no render reaches (each band's share of the pixels and of the summed error);
* by its sign: the share of pixels whose render lies more than ``--tol`` in front of the
  reference (the field holds a surface in front of it) or behind it;
* for the rendered points in front, what the keyframes measured there
  (:func:`neslam.geometry.depth_agreement`): *disagree* (free space in one keyframe, on the
  surface in another: the keyframes' own depth is inconsistent there), *free only* (every
  keyframe that sees the point looked through it: a floater the map should have cleared), or
  *unseen* (no keyframe reads a depth there).

The total equals the run's ``image.depth_l1_cm`` (printed beside it). Writes
``OUT/results.json`` and ``OUT/results.md``.

    .venv/bin/python benchmarks/render_errors.py runs/slam/tum-seed0 --out runs/render_errors
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def view_errors(ev, T: np.ndarray, frame, step: int, ref=None):
    """Rendered minus reference depth (m) on the pixels with a reference, those references,
    and the rendered points ``(P, 3)`` of those pixels (world frame). ``ref (H, W)``
    overrides the frame's clean (else sensor) depth, 0 = no reference."""
    from neslam.geometry import depth_to_world_points
    from neslam.slam.map_eval import eval_pixels

    out = ev.render(T, frame.intrinsics)
    if ref is None:
        ref = frame.depth_clean if frame.depth_clean is not None else frame.depth
    ref = eval_pixels(np.nan_to_num(np.asarray(ref, dtype=np.float64)), step)
    have = ref > 0
    K = frame.intrinsics.subsample(step).matrix_tensor("cpu", torch.float64)
    d = torch.from_numpy(out["depth"])[None, None]
    pts = depth_to_world_points(d, K, torch.as_tensor(T, dtype=torch.float64)[None])[0]
    return (out["depth"] - ref)[have], ref[have], pts[torch.from_numpy(have.reshape(-1))]


def breakdown(err: np.ndarray, ref: np.ndarray, far: float, tol: float) -> dict:
    """Depth L1 split by reference band and by sign (errors and references in metres)."""
    a = np.abs(err)
    total = max(float(a.sum()), 1e-12)
    bands = []
    edges = [(lo, min(lo + 1.0, far)) for lo in np.arange(0.0, far, 1.0)] + [(far, np.inf)]
    for lo, hi in edges:
        m = (ref >= lo) & (ref < hi) if np.isfinite(hi) else ref >= lo
        bands.append({"from_m": float(lo), "to_m": None if np.isinf(hi) else float(hi),
                      "pixels_pct": 100.0 * float(m.mean()),
                      "depth_l1_cm": 100.0 * float(a[m].mean()) if m.any() else float("nan"),
                      "median_cm": 100.0 * float(np.median(a[m])) if m.any() else float("nan"),
                      "error_share_pct": 100.0 * float(a[m].sum()) / total})
    inside = ref <= far
    return {"pixels": int(len(err)), "depth_l1_cm": 100.0 * float(a.mean()),
            "depth_l1_within_far_cm": 100.0 * float(a[inside].mean()) if inside.any() else None,
            "front_pct": 100.0 * float((err < -tol).mean()),
            "behind_pct": 100.0 * float((err > tol).mean()),
            "front_error_share_pct": 100.0 * float(a[err < -tol].sum()) / total,
            "bands": bands}


def keyframe_verdicts(points: torch.Tensor, keyframes, tol: float) -> dict:
    """Shares (%) of ``points (P, 3)`` the keyframes disagree on, saw through only, or never
    read a depth at."""
    from neslam.geometry import depth_agreement

    if points.shape[0] == 0:
        return {"points": 0, "disagree_pct": 0.0, "free_only_pct": 0.0, "unseen_pct": 0.0}
    poses = torch.stack([kf.pose for kf in keyframes]).double()
    depths = torch.stack([kf.depth for kf in keyframes]).double()
    c = depth_agreement(points, poses, depths, keyframes[0].intrinsics, tol)
    free, surf = c[:, 0] > 0, c[:, 1] > 0
    n = float(points.shape[0])
    return {"points": int(n), "disagree_pct": 100.0 * float((free & surf).sum()) / n,
            "free_only_pct": 100.0 * float((free & ~surf).sum()) / n,
            "unseen_pct": 100.0 * float((c[:, :2].sum(1) == 0).sum()) / n}


def markdown(res: dict) -> str:
    b = res["breakdown"]
    lines = [f"# Honest Depth L1 of {res['run']}", "",
             f"{res['views']} views, {b['pixels']} pixels; Depth L1 {b['depth_l1_cm']:.2f} cm "
             f"(metrics.json: {res['metrics_depth_l1_cm']}), within render.far "
             f"{b['depth_l1_within_far_cm']:.2f} cm", "",
             "| reference depth | pixels % | Depth L1 cm | median cm | share of the error % |",
             "| --- | --- | --- | --- | --- |"]
    for r in b["bands"]:
        to = "" if r["to_m"] is None else f"{r['to_m']:g}"
        lines.append(f"| {r['from_m']:g}-{to} m | {r['pixels_pct']:.1f} | {r['depth_l1_cm']:.2f} | "
                     f"{r['median_cm']:.2f} | {r['error_share_pct']:.1f} |")
    k = res["front_points"]
    lines += ["", f"Render more than {res['tol_m'] * 100:g} cm in front of the reference: "
              f"{b['front_pct']:.1f} % of pixels, {b['front_error_share_pct']:.1f} % of the error; "
              f"behind: {b['behind_pct']:.1f} % of pixels.", "",
              f"Those front points against the keyframes' depth: keyframes disagree "
              f"{k['disagree_pct']:.1f} %, seen through only {k['free_only_pct']:.1f} %, "
              f"unseen {k['unseen_pct']:.1f} %.", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    from neslam.slam.checkpoint import SavedRun
    from neslam.slam.map_eval import MapEvaluator, eval_indices
    from neslam.slam.system import reopen_dataset

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", help="a finished run folder (with checkpoint.pt and metrics.json)")
    p.add_argument("--tol", type=float, default=0.05, help="front / behind threshold (m)")
    p.add_argument("--out", default=None, help="default: RUN/render_errors")
    p.add_argument("--reference", default="frame", choices=("frame", "pseudo-gt"),
                   help="the frame's clean (else sensor) depth, or a real recording's TSDF "
                        "pseudo-GT at its GT poses (neslam.nets.pseudo_depth), trusted pixels")
    p.add_argument("--pgt-cache", default="runs/pseudo_depth", help="pseudo-GT cache")
    args = p.parse_args(argv)
    run = SavedRun(args.run)
    cfg, st = run.cfg, run.state
    o, r = cfg.output, cfg.render
    ds = reopen_dataset(run.dataset)
    metrics = json.loads((run.root / "metrics.json").read_text())
    ev = MapEvaluator(run.field, None, r.near, r.far, o.eval_step, o.eval_strat, o.eval_surface,
                      o.eval_passes, o.render_chunk)
    refs_of = None
    if args.reference == "pseudo-gt":
        from neslam.nets.pseudo_depth import load_or_make, target_depth

        if (run.dataset.get("stride") or 1) != 1:
            raise SystemExit("--reference pseudo-gt needs a run over every frame (stride 1)")
        z = load_or_make(run.dataset["root"], args.pgt_cache,
                         resolution=(ds.intrinsics.width, ds.intrinsics.height))
        refs_of = target_depth(z)
    pos_of = {idx: k for k, idx in enumerate(st.indices)}
    views = eval_indices(st.indices, o.eval_views)
    errs, refs, front = [], [], []
    with torch.no_grad():
        for i in views:
            e, ref, pts = view_errors(ev, st.poses[pos_of[i]].numpy(), ds[i], o.eval_step,
                                      None if refs_of is None else refs_of[i])
            errs.append(e)
            refs.append(ref)
            front.append(pts[torch.from_numpy(e < -args.tol)])
        err, ref = np.concatenate(errs), np.concatenate(refs)
        res = {"run": str(run.root), "views": len(views), "tol_m": args.tol,
               "reference": args.reference,
               "metrics_depth_l1_cm": metrics.get("image", {}).get("depth_l1_cm"),
               "breakdown": breakdown(err, ref, r.far, args.tol),
               "front_points": keyframe_verdicts(torch.cat(front), st.keyframes, args.tol)}
    out = Path(args.out) if args.out else run.root / "render_errors"
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(res, indent=2))
    md = markdown(res)
    (out / "results.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
