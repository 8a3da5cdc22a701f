"""Depth completion network vs raw sensor depth and classical hole fillers, held-out rooms.

For every held-out synthetic room (seeds no training or validation scene uses) and noise
preset, renders clean 320x240 views, corrupts them with the synthetic sensor model and
reports, against the clean depth:

* pixels where the input was valid: MAE / RMSE of D vs the raw noisy input;
* pixels where the input was missing: D vs cv2.inpaint (Telea and Navier-Stokes, on the
  16-bit depth) and nearest-valid-pixel fill;
* calibration of S: fraction of pixels with |D - D_gt| < S and < 2 S (68 % / 95 % ideal);
* inference ms per frame (median, this machine, ``--threads``).

``--real DATA...`` scores real recordings the same way against their TSDF pseudo-GT depth
(:mod:`neslam.nets.pseudo_depth`, fused at the ground-truth poses); the input is the
sensor's own depth. With ``--online-lr`` each real recording is scored a second time with
the online update on: after predicting a frame the net takes one Adam step on that frame's
Gaussian NLL against its own sensor depth (the only target there is without a map; in SLAM
the target is the map's rendered depth).

    python benchmarks/depth_completion_benchmark.py [--scenes 3 --views 8 --weights W]
        [--real ../shared/data/tum_fr1_rpy_mid --online-lr 1e-5]

Prints a table and writes ``runs/depth_benchmark/depth_completion.json`` (atomically).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import torch
from tqdm import tqdm

from neslam.data.synth import NOISE_PRESETS, add_depth_noise
from neslam.nets import LearnedDepthPrior
from neslam.nets.depth_completion import DepthCompletionNet, inpaint_fill_np, nearest_fill_np
from neslam.nets.depth_data import render_scene
from neslam.nets.pseudo_depth import load_or_make, target_depth

BENCH_SEED0 = 950  # training uses 100.., validation 900..


def errors(pred: np.ndarray, clean: np.ndarray, mask: np.ndarray) -> tuple[float, float, int]:
    """Sum |e|, sum e^2, count over ``mask`` (pooled over frames later)."""
    e = (pred - clean)[mask]
    return float(np.abs(e).sum()), float((e ** 2).sum()), int(mask.sum())


def pool(acc: dict) -> dict:
    out = {}
    for name, (s1, s2, n) in acc.items():
        n = max(n, 1)
        out[name] = {"mae_cm": 100 * s1 / n, "rmse_cm": 100 * np.sqrt(s2 / n)}
    return out


def score_frames(prior, triples, desc: str, online: bool = False,
                 never: np.ndarray | None = None) -> dict:
    """Net vs raw input and classical fillers on ``(color, input depth, target)`` triples.

    Target pixels (``target > 0``) whose input has a reading score the denoising, the rest
    the hole filling. With ``never (H, W)`` (pixels no frame of the recording measures: the
    registered depth's borders) the holes are also scored split into ``missing_border`` and
    ``missing_interior``.
    """
    fillers = ("net", "inpaint_telea", "inpaint_ns", "nearest")
    groups = ["missing"] + (["missing_border", "missing_interior"] if never is not None else [])
    acc = {k: [0.0, 0.0, 0] for k in ("valid/net", "valid/raw")}
    acc.update({f"{g}/{f}": [0.0, 0.0, 0] for g in groups for f in fillers})
    inside = {"1s": 0, "2s": 0, "n": 0, "1s_valid": 0, "n_valid": 0, "1s_missing": 0,
              "n_missing": 0}
    ms, cpu_ms = [], []
    for color, noisy, clean in tqdm(triples, desc=desc, unit="frame"):
        t, c = time.perf_counter(), time.process_time()
        D, S = prior.predict(color, noisy)
        ms.append(1000 * (time.perf_counter() - t))
        # CPU time of this process: what the frame costs on an idle core (wall time on a
        # shared machine mostly measures the other jobs)
        cpu_ms.append(1000 * (time.process_time() - c))
        gt = clean > 0
        valid, missing = gt & (noisy > 0), gt & (noisy <= 0)
        fills = {"net": D, "inpaint_telea": inpaint_fill_np(noisy, cv2.INPAINT_TELEA),
                 "inpaint_ns": inpaint_fill_np(noisy, cv2.INPAINT_NS),
                 "nearest": nearest_fill_np(noisy)}
        for key, pred in (("valid/net", D), ("valid/raw", noisy)):
            for j, v in enumerate(errors(pred, clean, valid)):
                acc[key][j] += v
        masks = {"missing": missing}
        if never is not None:
            masks.update(missing_border=missing & never, missing_interior=missing & ~never)
        for name, pred in fills.items():
            for g, m in masks.items():
                for j, v in enumerate(errors(pred, clean, m)):
                    acc[f"{g}/{name}"][j] += v
        err = np.abs(D - clean)
        for tag, m in (("", gt), ("_valid", valid), ("_missing", missing)):
            inside["1s" + tag] += int((err[m] < S[m]).sum())
            inside["n" + tag] += int(m.sum())
        inside["2s"] += int((err[gt] < 2 * S[gt]).sum())
        if online:  # after the frame is scored: the update never sees its own score
            prior.update(SimpleNamespace(color=color, depth=noisy), noisy)
    res = pool(acc)
    res["calibration"] = {
        "within_1s": inside["1s"] / max(inside["n"], 1),
        "within_2s": inside["2s"] / max(inside["n"], 1),
        "within_1s_valid": inside["1s_valid"] / max(inside["n_valid"], 1),
        "within_1s_missing": inside["1s_missing"] / max(inside["n_missing"], 1),
    }
    res["missing_fraction"] = inside["n_missing"] / max(inside["n"], 1)
    res["ms_per_frame_median"] = float(np.median(ms))
    res["cpu_ms_per_frame_median"] = float(np.median(cpu_ms))
    res["n_frames"] = len(triples)
    return res


def run_preset(prior, frames, preset: str, seed: int) -> dict:
    """:func:`score_frames` on clean synthetic frames corrupted with noise ``preset``."""
    params = NOISE_PRESETS[preset]
    triples = [(color, add_depth_noise(clean, np.random.default_rng([seed, i]), params), clean)
               for i, (color, clean) in enumerate(frames)]
    return score_frames(prior, triples, f"bench {preset}")


def run_real(prior, data: str, cache: str, online: bool = False) -> dict:
    """:func:`score_frames` on a real recording against its TSDF pseudo-GT
    (:mod:`neslam.nets.pseudo_depth`); the input is the sensor's own depth."""
    z = load_or_make(data, cache)
    target = target_depth(z)
    triples = [(z["color"][i].astype(np.float32), z["raw"][i], target[i])
               for i in range(len(target))]
    return score_frames(prior, triples, f"bench {Path(data).name}", online,
                        never=(z["raw"] <= 0).all(0))


def slam_comparison(data: str, frames: int | None, overrides: list[str], out_dir: Path,
                    net: DepthCompletionNet) -> dict:
    """Two ``NeSLAM`` runs on ``data``: the config's raw-depth prior vs the learned prior."""
    from neslam.data import open_dataset
    from neslam.slam.cli import default_config_path
    from neslam.slam.config import load_config
    from neslam.slam.system import NeSLAM, dataset_kind

    dataset = open_dataset(data, max_frames=frames)
    cfg = load_config(default_config_path(dataset_kind(dataset)), overrides)
    res = {}
    for name, prior in (("raw_depth", None), ("depth_net", LearnedDepthPrior(net))):
        t = time.perf_counter()
        m = NeSLAM(cfg, depth_prior=prior).run(dataset, out_dir / name, overwrite=True)
        res[name] = {"wall_s": time.perf_counter() - t, **{k: m.get(k) for k in (
            "image", "trajectory", "reconstruction", "errors")}}
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", default=None, help="default: the shipped weights")
    p.add_argument("--scenes", type=int, default=3)
    p.add_argument("--views", type=int, default=8)
    p.add_argument("--presets", nargs="+", default=["default", "heavy"],
                   choices=sorted(NOISE_PRESETS))
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/depth_benchmark/depth_completion.json")
    p.add_argument("--real", nargs="*", default=[], metavar="DATA",
                   help="real recordings with GT poses, scored against their TSDF pseudo-GT")
    p.add_argument("--pgt-cache", default="runs/pseudo_depth", help="pseudo-GT cache")
    p.add_argument("--online-lr", type=float, default=0.0,
                   help="> 0: also score each real recording with the online update at this lr")
    p.add_argument("--slam", nargs="*", default=[], metavar="DATA",
                   help="also run NeSLAM with / without the network on these datasets")
    p.add_argument("--slam-frames", type=int, default=None)
    p.add_argument("--slam-set", action="append", default=[], metavar="KEY=VALUE",
                   help="SLAM config override for both runs (repeatable)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    net = DepthCompletionNet.from_pretrained(args.weights)
    prior = LearnedDepthPrior(net)
    frames = []
    for s in range(BENCH_SEED0, BENCH_SEED0 + args.scenes):
        color, depth = render_scene(s, args.views)
        frames += list(zip(color, depth))
    with torch.no_grad():
        prior.predict(frames[0][0], frames[0][1])  # warm-up, not timed
    report = {"weights": str(args.weights or "shipped"), "scene_seeds":
              [BENCH_SEED0, BENCH_SEED0 + args.scenes - 1], "views_per_scene": args.views,
              "resolution": [320, 240], "threads": args.threads,
              "presets": {pr: run_preset(prior, frames, pr, args.seed) for pr in args.presets}}
    for data in args.real:
        report["presets"][f"real:{Path(data).name}"] = run_real(prior, data, args.pgt_cache)
        if args.online_lr > 0:
            report["presets"][f"real:{Path(data).name}:online"] = run_real(
                LearnedDepthPrior(net, online=True, lr=args.online_lr), data, args.pgt_cache, True)
    for data in args.slam:
        report.setdefault("slam", {})[data] = slam_comparison(
            data, args.slam_frames, args.slam_set,
            Path(args.out).parent / f"slam_{Path(data).name}", net)
        print(json.dumps(report["slam"][data], indent=1, default=str))
    for pr, r in report["presets"].items():
        print(f"\n== {pr} ({r['n_frames']} frames, "
              f"{100 * r['missing_fraction']:.1f}% missing) ==")
        print(f"{'pixels / method':32s} {'MAE cm':>8s} {'RMSE cm':>8s}")
        for k, v in r.items():
            if isinstance(v, dict) and "mae_cm" in v:
                print(f"{k:32s} {v['mae_cm']:8.3f} {v['rmse_cm']:8.3f}")
        c = r["calibration"]
        print(f"|D-Dgt| < S: {100 * c['within_1s']:.1f}%   < 2S: {100 * c['within_2s']:.1f}%"
              f"   (valid {100 * c['within_1s_valid']:.1f}%, missing "
              f"{100 * c['within_1s_missing']:.1f}%)")
        print(f"inference: {r['ms_per_frame_median']:.0f} ms/frame wall, "
              f"{r['cpu_ms_per_frame_median']:.0f} ms CPU (median; {args.threads} thread(s), "
              f"load average {os.getloadavg()[0]:.1f})")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(report, indent=1, default=str))
    os.replace(tmp, out)
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
