"""The neural map beside TSDF fusion at the same poses (the map issue's table).

For each dataset and seed: ``neslam run`` (the dataset's preset, full SLAM or
``--mapping-only``), then TSDF fusion of every frame at the trajectory that run estimated.
Both meshes get the same figures: Acc / Comp / Comp-ratio against the GT mesh (synthetic
rooms), the mesh's Depth L1 against the reference depth at the run's evaluation views (with
the share of pixels it covers) and its floater share against those views. The neural map's
own rendered figures (Depth L1, PSNR, rendered from the field alone) come from its
metrics.json. Writes ``OUT/results.json`` and ``OUT/results.md`` (means and spread over seeds)
and a picture of each mesh (``OUT/<dataset>/seed<k>/{neslam,tsdf}_view.png``).

    .venv/bin/python benchmarks/map_benchmark.py --synth 100 \\
        --data ../shared/data/tum_fr1_rpy_200 --seeds 0 1 2 --out runs/map_bench
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

FIGURES = [  # (key, label, format)
    ("ate_rmse_cm", "ATE cm", "{:.2f}"),
    ("accuracy_cm", "Acc cm", "{:.2f}"),
    ("completion_cm", "Comp cm", "{:.2f}"),
    ("completion_ratio", "Comp-ratio %", "{:.1f}"),
    ("depth_l1_cm", "Depth L1 cm (render)", "{:.2f}"),
    ("psnr_db", "PSNR dB (render)", "{:.2f}"),
    ("mesh_depth_l1_cm", "mesh Depth L1 cm", "{:.2f}"),
    ("mesh_hit_pct", "mesh covers %", "{:.1f}"),
    ("floaters_pct", "floaters %", "{:.2f}"),
    ("s_per_frame", "s/frame (whole process)", "{:.2f}"),
]


def run_neslam(data: Path, out: Path, seed: int, mapping_only: bool, sets: list[str],
               resolution: str | None, reuse: bool) -> dict:
    from neslam.data import open_dataset
    from neslam.slam import NeSLAM
    from neslam.slam.cli import default_config_path, parse_resolution
    from neslam.slam.config import load_config
    from neslam.slam.system import dataset_kind

    if reuse and (out / "metrics.json").is_file():
        return json.loads((out / "metrics.json").read_text())
    ds = open_dataset(data, resolution=parse_resolution(resolution))
    over = [f"seed={seed}"] + (["mapping_only=true"] if mapping_only else []) + list(sets)
    cfg = load_config(default_config_path(dataset_kind(ds)), over)
    return NeSLAM(cfg).run(ds, out, overwrite=True)


def mesh_figures(mesh, ds, views: list[int], step: int, poses: np.ndarray, seed: int) -> dict:
    """Depth L1 / coverage of ``mesh`` at the evaluation views and its floater share there."""
    from neslam.eval.floaters import floater_share
    from neslam.slam.map_eval import MapEvaluator

    if len(mesh.faces) == 0:
        return {}
    ev = MapEvaluator(None, mesh, 0.0, 0.0, step)
    depths = []
    for k, i in enumerate(views):
        f = ds[i]
        ev.view(i, poses[k], f.intrinsics, f.color,
                f.depth_clean if f.depth_clean is not None else f.depth)
        depths.append(np.nan_to_num(f.depth).astype(np.float32))
    res = ev.summary()
    out = {k: res[k] for k in ("mesh_depth_l1_cm", "mesh_hit_pct")}
    out["floaters_pct"] = floater_share(mesh, poses, np.stack(depths), ds.intrinsics,
                                        seed=seed)
    return out


def evaluate(data: Path, run_dir: Path, metrics: dict, seed: int, resolution: str | None,
             synthetic: bool) -> dict:
    """Rows ``{"neslam": {...}, "tsdf": {...}}`` of one run."""
    import cv2
    import trimesh
    import yaml

    from neslam.baselines.tsdf import fuse_dataset
    from neslam.data import open_dataset
    from neslam.data.trajectory import read_tum_trajectory
    from neslam.eval.trajectory import associate
    from neslam.geometry import cast_mesh
    from neslam.slam.cli import parse_resolution
    from neslam.slam.outputs import mesh_view_poses, reconstruction_metrics
    from neslam.viz import shade_mesh_view

    ds = open_dataset(data, resolution=parse_resolution(resolution))
    cfg = yaml.safe_load((run_dir / "config.yaml").read_text())
    stamps, traj = read_tum_trajectory(run_dir / "trajectory.txt")
    poses = np.full((len(ds), 4, 4), np.nan)
    i_ds, i_tr = associate(ds.timestamps(), stamps)
    poses[i_ds] = traj[i_tr]
    img = metrics.get("image", {})
    views = [v for v in img.get("views", []) if np.isfinite(poses[v]).all()]
    tsdf = fuse_dataset(ds, poses, progress=False).mesh()
    meshes = {"neslam": trimesh.load(run_dir / "mesh.ply", process=False, force="mesh"),
              "tsdf": trimesh.Trimesh(vertices=tsdf[0], faces=tsdf[1],
                                      vertex_colors=None if tsdf[2] is None else
                                      np.clip(tsdf[2] * 255, 0, 255).astype(np.uint8),
                                      process=False)}
    gt = ds.gt_poses()
    have_gt = np.isfinite(gt.reshape(len(gt), -1)).all(1)
    rows = {}
    pic_pose = mesh_view_poses([poses[v] for v in views], meshes["neslam"], 2)[-1:]
    for name, mesh in meshes.items():
        row = mesh_figures(mesh, ds, views, cfg["output"]["eval_step"], poses[views], seed)
        if synthetic and len(mesh.faces):
            rec = reconstruction_metrics(Path(data) / "mesh.ply", mesh,
                                         gt[have_gt][:: max(1, int(have_gt.sum()) // 50)],
                                         ds.intrinsics, seed=seed)
            row.update({k: rec[k] for k in ("accuracy_cm", "completion_cm", "completion_ratio")})
        if len(mesh.faces) and pic_pose:
            pic = shade_mesh_view(mesh, cast_mesh(mesh, pic_pose[0], ds.intrinsics))
            cv2.imwrite(str(run_dir.parent / f"{name}_view.png"), pic)
        rows[name] = row
    rows["neslam"].update({k: img.get(k) for k in ("depth_l1_cm", "psnr_db")})
    tr, t = metrics.get("trajectory", {}), metrics.get("timing", {})
    rows["neslam"]["ate_rmse_cm"] = tr.get("ate_rmse_cm")
    rows["neslam"]["s_per_frame"] = t.get("run_s_per_frame", t.get("s_per_frame"))
    rows["neslam"]["floaters_keyframes_pct"] = metrics.get("mesh", {}).get("floaters_pct")
    return rows


def summarise(per_seed: list[dict]) -> dict:
    """Mean, sample std and the values of each figure over the seeds."""
    from benchmarks.common import mean_std

    out: dict = {}
    for key in {k for r in per_seed for k in r}:
        vals = [r[key] for r in per_seed if isinstance(r.get(key), (int, float))
                and np.isfinite(r[key])]
        if vals:
            mean, std = mean_std(vals)
            out[key] = {"mean": mean, "std": std, "values": vals}
    return out


def markdown(results: dict) -> str:
    lines = []
    for data, res in results.items():
        lines += [f"### {data} (seeds {res['seeds']}; {res['mode']})", "",
                  "| figure | neslam | TSDF fusion, same poses |", "| --- | --- | --- |"]
        for key, label, fmt in FIGURES:
            cells = []
            for m in ("neslam", "tsdf"):
                s = res[m].get(key)
                cells.append("-" if s is None else
                             f"{fmt.format(s['mean'])} +- {fmt.format(s['std'])}")
            if cells != ["-", "-"]:
                lines.append(f"| {label} | {cells[0]} | {cells[1]} |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", action="append", default=[], help="dataset folder (repeatable)")
    p.add_argument("--synth", type=int, default=0,
                   help="also generate and run a synthetic room of this many frames")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--mapping-only", action="store_true", help="map at the GT poses")
    p.add_argument("--set", action="append", default=[], help="config override (repeatable)")
    p.add_argument("--resolution", default="320x240")
    p.add_argument("--out", default="runs/map_bench")
    p.add_argument("--reuse", action="store_true", help="keep finished runs in OUT")
    args = p.parse_args(argv)
    out = Path(args.out)
    datasets = [Path(d) for d in args.data]
    if args.synth:
        from benchmarks.common import synthetic_room

        datasets.insert(0, synthetic_room(out, args.synth))
    results = {}
    for data in datasets:
        synthetic = (data / "mesh.ply").is_file()
        per = {"neslam": [], "tsdf": []}
        for seed in args.seeds:
            run_dir = out / data.name / f"seed{seed}" / "neslam"
            m = run_neslam(data, run_dir, seed, args.mapping_only, args.set,
                           None if synthetic else args.resolution, args.reuse)
            rows = evaluate(data, run_dir, m, seed, None if synthetic else args.resolution,
                            synthetic)
            for k in per:
                per[k].append(rows[k])
            print(data.name, f"seed {seed}:", json.dumps(rows, default=float))
        results[data.name] = {"seeds": args.seeds, "sets": args.set,
                              "mode": "mapping only (GT poses)" if args.mapping_only
                              else "full SLAM", "per_seed": per,
                              **{k: summarise(v) for k, v in per.items()}}
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=2, default=float) + "\n")
    md = markdown(results)
    (out / "results.md").write_text(md + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
