"""How well a colour field can fit a run's frames at its geometry: capacity against training.

Takes a finished run folder (its checkpoint), keeps the map's geometry and trains a fresh
colour hash and colour decoder (``NeuralField.surface_color``) on every keyframe's observed
surface points (the depth prior back-projected at the tracked pose), ``--points`` a step;
then scores PSNR on those points (training) and on the surface points of a few frames that
were never keyframes (held out), beside the run's own colour field at the same points.
Variants override field settings of the fresh colour field (``name:key=value,...``).
Writes ``OUT/results.json``.

    .venv/bin/python benchmarks/color_capacity.py runs/slam/my_run --steps 300 \\
        base: t19:hash_log2_table=19 --out runs/color_capacity
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def surface_points(depth, color, pose, intrinsics, step: int = 1):
    """World points ``(M, 3)`` of the pixels with depth (every ``step``-th) and their colour."""
    from neslam.geometry import pixel_rays

    H, W = depth.shape
    v, u = torch.meshgrid(torch.arange(0, H, step), torch.arange(0, W, step), indexing="ij")
    uv = torch.stack([u, v], -1).reshape(-1, 2).float()
    o, d = pixel_rays(uv[None], intrinsics.matrix_tensor("cpu"), pose[None].float())
    D = depth[::step, ::step].reshape(-1)
    C = color[::step, ::step].reshape(-1, 3)
    ok = D > 0
    return (o[0] + d[0] * D[:, None])[ok], C[ok]


def fresh_color(field, **overrides):
    """A copy of ``field`` with a new colour hash and colour decoder (seeded)."""
    from neslam.field.decoders import ColorDecoder
    from neslam.field.hashgrid import HashGrid

    f = copy.deepcopy(field)
    f.cfg = cfg = dataclasses.replace(f.cfg, **overrides)
    f.grids["color"] = HashGrid(cfg.hash_levels, cfg.hash_features, cfg.hash_log2_table,
                                cfg.hash_coarsest, cfg.hash_finest,
                                generator=torch.Generator().manual_seed(0), kernel=cfg.kernel)
    torch.manual_seed(0)
    f.color_decoder = ColorDecoder(cfg)
    return f


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", help="a finished run folder (with checkpoint.pt)")
    p.add_argument("variants", nargs="*", default=["base:"], help="name:key=value,...")
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--points", type=int, default=8192)
    p.add_argument("--held", type=int, default=8, help="held-out frames scored")
    p.add_argument("--out", default="runs/color_capacity")
    args = p.parse_args(argv)
    from neslam.eval.image import psnr
    from neslam.slam.checkpoint import SavedRun
    from neslam.slam.system import reopen_dataset

    run = SavedRun(args.run)
    st = run.state
    ds = reopen_dataset(run.dataset)
    X, C = zip(*[surface_points(kf.depth.cpu(), kf.color.cpu(), kf.pose.cpu(), kf.intrinsics)
                 for kf in st.keyframes])
    X, C = torch.cat(X), torch.cat(C)
    kf_idx = {kf.index for kf in st.keyframes}
    held = [i for i in st.indices if i not in kf_idx]
    held = held[::max(1, len(held) // args.held)][:args.held]
    HX, HC = zip(*[surface_points(torch.from_numpy(np.nan_to_num(ds[i].depth)),
                                  torch.from_numpy(ds[i].color), run.pose_of(i),
                                  ds[i].intrinsics, 2) for i in held])
    HX, HC = torch.cat(HX), torch.cat(HC)

    def score(f):
        with torch.no_grad():
            tr = psnr(np.clip(f.color(X[::7]).numpy(), 0, 1), C[::7].numpy())
            he = psnr(np.clip(f.color(HX).numpy(), 0, 1), HC.numpy())
        return float(tr), float(he)

    own_train, own_held = score(run.field)
    print(f"{len(X)} training points, {len(HX)} held-out points of frames {held}")
    print(f"the run's colour field: training {own_train:.2f} dB, held out {own_held:.2f} dB")
    rows = []
    for spec in args.variants:
        name, _, kv = spec.partition(":")
        kw = {}
        for item in filter(None, kv.split(",")):
            k, v = item.split("=")
            kw[k] = type(getattr(run.field.cfg, k))(v)
        f = fresh_color(run.field, **kw)
        opt = torch.optim.Adam([{"params": [f.grids["color"].feat], "lr": run.cfg.mapping.lr_color},
                                {"params": list(f.color_decoder.parameters()),
                                 "lr": run.cfg.mapping.lr_decoder}])
        gen = torch.Generator().manual_seed(1)
        t0 = time.perf_counter()
        for _ in range(args.steps):
            idx = torch.randint(len(X), (args.points,), generator=gen)
            loss = (f.surface_color(X[idx]) - C[idx]).abs().mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        tr, he = score(f)
        rows.append({"variant": name, "overrides": kw, "steps": args.steps, "train_psnr_db": tr,
                     "held_psnr_db": he, "seconds": time.perf_counter() - t0})
        print(f"{name:12s} {args.steps} steps: training {tr:.2f} dB, held out {he:.2f} dB")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(
        {"run": str(args.run), "points": args.points, "held_frames": held,
         "run_train_psnr_db": own_train, "run_held_psnr_db": own_held, "variants": rows},
        indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
