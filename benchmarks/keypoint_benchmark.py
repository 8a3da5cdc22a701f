"""Keypoint detector benchmark: KeypointNet vs OpenCV ORB / SIFT / GFTT, before/after refinement.

Homography pairs (SuperPoint protocol) are made from held-out frames: TUM fr1/rpy frames
>= 140 (the trainer uses [0, 140)) and a synthetic room of another seed than the trainer's.
Per detector (same top-k): repeatability within 3 px, and homography accuracy: the share of
pairs whose estimated homography (cv2.findHomography, RANSAC, on mutual matches) moves the
image corners less than 3 px from the truth.

Refinement: the net is refined with :class:`KeypointRefiner` on keyframes of the synthetic
sequence, with the room's ground-truth renderer as ``render_fn`` (no neural map needed), and
evaluated before/after on that sequence's other frames: homography pairs, and 3D
repeatability on real frame pairs (keypoints moved by GT depth and pose). 3D repeatability is
also scored on the recorded TUM frames >= 140 (sensor depth, mocap poses), so a net refined
online during a TUM run (``keypoint_net_refined.pt`` of its run folder) can be scored with
``--compare NAME=PATH`` before/after on the sequence it was refined on.

    .venv/bin/python benchmarks/keypoint_benchmark.py [--weights W] [--k 300] [--out DIR]
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from neslam.geometry import preset, relative_pose, warp_homography
from neslam.nets.homographies import inside_image, sample_homography, warp_points
from neslam.nets.keypoint_matching import mutual_nn_match, project_keypoints
from neslam.nets.keypoint_net import KeypointNet, to_gray
from neslam.nets.keypoint_refiner import KeypointRefiner

TUM = Path(__file__).resolve().parents[2] / "shared" / "data" / "tum_fr1_rpy_200"
THRESH_PX = 3.0


# --- detectors: image uint8 (H, W) -> (uv (N, 2) float, descriptors, matcher norm) ---------

def detect_cv(name: str, img: np.ndarray, k: int):
    if name == "gftt":
        c = cv2.goodFeaturesToTrack(img, maxCorners=k, qualityLevel=0.01, minDistance=4)
        kps = [cv2.KeyPoint(float(x), float(y), 31) for x, y in
               (c.reshape(-1, 2) if c is not None else [])]
        kps, desc = cv2.ORB_create(nfeatures=k).compute(img, kps)
        norm = cv2.NORM_HAMMING
    elif name == "orb":
        kps, desc = cv2.ORB_create(nfeatures=k).detectAndCompute(img, None)
        norm = cv2.NORM_HAMMING
    elif name == "sift":
        kps, desc = cv2.SIFT_create(nfeatures=k).detectAndCompute(img, None)
        norm = cv2.NORM_L2
    else:
        raise ValueError(name)
    kps = list(kps or [])
    uv = np.array([p.pt for p in kps], np.float64).reshape(-1, 2)
    return uv[:k], (None if desc is None else desc[:k]), norm


def match_cv(da, db, norm) -> np.ndarray:
    if da is None or db is None or len(da) == 0 or len(db) == 0:
        return np.zeros((0, 2), int)
    m = cv2.BFMatcher(norm, crossCheck=True).match(da, db)
    return np.array([[x.queryIdx, x.trainIdx] for x in m], int).reshape(-1, 2)


class NetDetector:
    def __init__(self, net, k):
        self.net, self.k = net, k

    def __call__(self, img: np.ndarray):
        # a tiny threshold: the net returns its best k like the OpenCV detectors do, so
        # repeatability is compared at equal keypoint counts
        out = self.net.detect(torch.from_numpy(img.astype(np.float32) / 255.0), k=self.k,
                              threshold=1e-4)
        return out["uv"].double().numpy(), out["desc"], None


class NetSiftDetector(NetDetector):
    """Net keypoints with SIFT descriptors: detector quality apart from the net's descriptor."""

    def __call__(self, img: np.ndarray):
        uv, _, _ = super().__call__(img)
        kps = [cv2.KeyPoint(float(u), float(v), 12) for u, v in uv]
        kps, desc = cv2.SIFT_create().compute(img, kps)
        return np.array([p.pt for p in kps], np.float64).reshape(-1, 2), desc, cv2.NORM_L2


def match_any(da, db, norm):
    if torch.is_tensor(da):
        return mutual_nn_match(da, db).numpy()
    return match_cv(da, db, norm)


# --- metrics -------------------------------------------------------------------------------

def repeatability(uv_a, uv_b, H_ab, shape) -> tuple[int, int]:
    """(repeated, total) over both directions, counting only points visible in the other."""
    h, w = shape
    Ht = torch.from_numpy(np.asarray(H_ab, np.float64))
    rep = tot = 0
    for src, dst, Hm in ((uv_a, uv_b, Ht), (uv_b, uv_a, torch.linalg.inv(Ht))):
        if len(src) == 0:
            continue
        p = warp_points(torch.from_numpy(src), Hm)
        p = p[inside_image(p, h, w)]
        tot += len(p)
        if len(p) and len(dst):
            d = torch.cdist(p, torch.from_numpy(dst)).min(1).values
            rep += int((d <= THRESH_PX).sum())
    return rep, tot


def homography_correct(uv_a, uv_b, matches, H_ab, shape) -> bool:
    if len(matches) < 4:
        return False
    H_est, _ = cv2.findHomography(uv_a[matches[:, 0]], uv_b[matches[:, 1]], cv2.RANSAC,
                                  THRESH_PX)
    if H_est is None:
        return False
    h, w = shape
    c = torch.tensor([[0.0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], dtype=torch.float64)
    err = (warp_points(c, torch.from_numpy(H_est)) - warp_points(c, torch.as_tensor(H_ab))
           ).norm(dim=1)
    return bool(err.mean() < THRESH_PX)


def evaluate_pairs(detector, pairs) -> dict:
    rep = tot = correct = 0
    n_kp = []
    t0 = time.perf_counter()
    for a, b, H_ab in pairs:
        ua, da, norm = detector(a)
        ub, db, _ = detector(b)
        n_kp += [len(ua), len(ub)]
        r, t = repeatability(ua, ub, H_ab, a.shape)
        rep, tot = rep + r, tot + t
        correct += homography_correct(ua, ub, match_any(da, db, norm), H_ab, a.shape)
    return {"repeatability": rep / max(tot, 1), "homography_acc": correct / max(len(pairs), 1),
            "mean_keypoints": float(np.mean(n_kp)), "n_pairs": len(pairs),
            "ms_per_image": 1000 * (time.perf_counter() - t0) / max(2 * len(pairs), 1)}


def repeatability_3d(detector, frames, gap=3) -> float:
    """Keypoints of frame i moved by GT depth + pose into frame i+gap, matched within 3 px."""
    rep = tot = 0
    for i in range(len(frames) - gap):
        ga, da, Ta, K = frames[i]
        gb, db, Tb, _ = frames[i + gap]
        ua = torch.from_numpy(detector(ga)[0])
        ub = torch.from_numpy(detector(gb)[0])
        if len(ua) == 0:
            continue
        d = torch.from_numpy(da)[ua[:, 1].round().long(), ua[:, 0].round().long()].double()
        T_ba = relative_pose(torch.from_numpy(Tb), torch.from_numpy(Ta))
        p, ok = project_keypoints(ua, d, T_ba, torch.from_numpy(K))
        ok &= inside_image(p, *ga.shape)
        p = p[ok]
        tot += len(p)
        if len(p) and len(ub):
            rep += int((torch.cdist(p, ub).min(1).values <= THRESH_PX).sum())
    return rep / max(tot, 1)


# --- data ----------------------------------------------------------------------------------

def to_u8(gray: np.ndarray) -> np.ndarray:
    return np.clip(np.round(gray * 255), 0, 255).astype(np.uint8)


def make_pairs(grays, rng) -> list:
    pairs = []
    for g in grays:
        H = sample_homography(rng, *g.shape)
        w, _ = warp_homography(torch.from_numpy(np.float32(g))[None, None], H.float())
        pairs.append((to_u8(g), to_u8(w[0, 0].numpy()), H.numpy()))
    return pairs


def tum_frames(n, size) -> list[np.ndarray]:
    from neslam.data.io import read_color

    files = sorted((TUM / "rgb").glob("*.png"))[140:]
    files = files[:: max(1, len(files) // n)][:n]
    h, w = size
    return [to_gray(cv2.resize(read_color(f), (w, h), interpolation=cv2.INTER_AREA))[0, 0]
            .numpy() for f in files]


def tum_sequence(size, first: int = 140) -> list:
    """Real frames (grey, depth, T_wc, K) of TUM fr1/rpy from ``first`` on, with mocap poses:
    3-D repeatability on the recorded sequence (what the online refinement is for)."""
    from neslam.data import open_dataset

    h, w = size
    ds = open_dataset(TUM, resolution=(w, h))
    out = []
    for i in range(first, len(ds)):
        f = ds[i]
        if f.pose is None or not np.isfinite(f.pose).all():
            continue
        out.append((to_u8(to_gray(f.color)[0, 0].numpy()), np.asarray(f.depth, np.float64),
                    np.asarray(f.pose, np.float64), f.intrinsics.matrix()))
    return out


def synth_sequence(n, size, seed):
    """Frames (grey, depth, T_wc, K), the renderer and intrinsics of a held-out room."""
    from neslam.data.synth.camera_path import camera_path
    from neslam.data.synth.render import Renderer
    from neslam.data.synth.scene import build_room

    h, w = size
    room = build_room(seed, TUM / "rgb" if (TUM / "rgb").is_dir() else None)
    intr = preset("tum_fr1").without_distortion().resize(w, h)
    render = Renderer(room, intr)
    poses = camera_path(n, np.random.default_rng([seed, 1]), room.room_min, room.room_max)
    frames, colors = [], []
    for T in tqdm(poses, desc="render held-out room", unit="frame", mininterval=5):
        r = render(T)
        colors.append(r["color"])
        frames.append((to_u8(to_gray(r["color"])[0, 0].numpy()), r["depth"], T, intr.matrix()))

    def render_fn(T_wc, _intr):
        r = render(T_wc)
        return r["color"], r["depth"]

    return frames, colors, render_fn, intr


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", type=Path, default=None)
    p.add_argument("--compare", nargs="*", default=[], metavar="NAME=WEIGHTS",
                   help="extra KeypointNet weights to benchmark beside the main ones")
    p.add_argument("--k", type=int, default=300)
    p.add_argument("--pairs", type=int, default=20, help="homography pairs per image set")
    p.add_argument("--size", type=int, nargs=2, default=(240, 320), metavar=("H", "W"))
    p.add_argument("--synth-seed", type=int, default=7)
    p.add_argument("--seq-frames", type=int, default=48)
    p.add_argument("--keyframe-every", type=int, default=8)
    p.add_argument("--refine-steps", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, default=Path("runs/keypoint_benchmark"))
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    t_start = time.perf_counter()
    net = KeypointNet.from_pretrained(args.weights)
    size = tuple(args.size)

    frames, colors, render_fn, intr = synth_sequence(args.seq_frames, size, args.synth_seed)
    is_kf = np.zeros(len(frames), bool)
    is_kf[:: args.keyframe_every] = True
    eval_frames = [f for f, kf in zip(frames, is_kf) if not kf]
    rng = np.random.default_rng(args.seed)
    sets = {"synthetic_room": make_pairs([f[0] / 255.0 for f in eval_frames][: args.pairs], rng)}
    if (TUM / "rgb").is_dir():
        sets["tum_fr1_rpy_heldout"] = make_pairs(tum_frames(args.pairs, size), rng)

    # frames >= 140 of the real sequence, moved by their depth and mocap pose
    tum_seq = tum_sequence(size) if (TUM / "rgb").is_dir() else []
    detectors = {"keypoint_net": NetDetector(net, args.k)}
    detectors["keypoint_net+sift_desc"] = NetSiftDetector(net, args.k)
    for spec in args.compare:
        name, _, path = spec.partition("=")
        detectors[name] = NetDetector(KeypointNet.load(path), args.k)
    for name in ("orb", "sift", "gftt"):
        detectors[name] = (lambda img, n=name: detect_cv(n, img, args.k))
    results = {"k": args.k, "size": list(size), "threshold_px": THRESH_PX, "sets": {}}
    for set_name, pairs in sets.items():
        results["sets"][set_name] = {}
        for det_name, det in detectors.items():
            results["sets"][set_name][det_name] = evaluate_pairs(det, pairs)
        seq = {"synthetic_room": eval_frames, "tum_fr1_rpy_heldout": tum_seq}[set_name]
        results["sets"][set_name]["_3d_repeatability"] = {
            n: repeatability_3d(d, seq) for n, d in detectors.items()}

    # refinement on the sequence's keyframes, GT-scene renderer as render_fn
    refined = copy.deepcopy(net)
    refiner = KeypointRefiner(refined, render_fn, steps=args.refine_steps, seed=args.seed)
    log = []
    t0 = time.perf_counter()
    for i in tqdm(np.flatnonzero(is_kf), desc="refine keyframes", unit="kf"):
        g, d, T, _ = frames[i]
        log.append(refiner.refine(colors[i], d, T, intr))
    refine_s = time.perf_counter() - t0
    ref_det = NetDetector(refined, args.k)
    results["refinement"] = {
        "render_fn": "synthetic room ground-truth renderer (not a neural map)",
        "keyframes": int(is_kf.sum()), "steps_per_keyframe": args.refine_steps,
        "seconds_per_keyframe": refine_s / max(int(is_kf.sum()), 1),
        "loss_log": log,
        "before": {"homography_pairs": results["sets"]["synthetic_room"]["keypoint_net"],
                   "repeatability_3d": results["sets"]["synthetic_room"]["_3d_repeatability"][
                       "keypoint_net"]},
        "after": {"homography_pairs": evaluate_pairs(ref_det, sets["synthetic_room"]),
                  "repeatability_3d": repeatability_3d(ref_det, eval_frames)},
    }
    if "tum_fr1_rpy_heldout" in sets:
        results["refinement"]["after_on_tum"] = evaluate_pairs(ref_det,
                                                               sets["tum_fr1_rpy_heldout"])
    results["wall_s"] = time.perf_counter() - t_start

    for set_name, r in results["sets"].items():
        print(f"\n{set_name} ({len(sets[set_name])} pairs, top-{args.k}, {size[1]}x{size[0]})")
        print(f"{'detector':22s} {'repeat.':>8s} {'H-acc':>7s} {'#kp':>6s} {'ms/img':>7s} "
              f"{'3D-rep':>7s}")
        for n in detectors:
            m = r[n]
            r3 = r["_3d_repeatability"].get(n, float("nan"))
            print(f"{n:22s} {m['repeatability']:8.3f} {m['homography_acc']:7.3f} "
                  f"{m['mean_keypoints']:6.0f} {m['ms_per_image']:7.1f} {r3:7.3f}")
    rf = results["refinement"]
    print(f"\nrefinement ({rf['keyframes']} keyframes, {rf['seconds_per_keyframe']:.1f} s/kf)")
    for when in ("before", "after"):
        h = rf[when]["homography_pairs"]
        print(f"{when:7s} repeat. {h['repeatability']:.3f}  H-acc {h['homography_acc']:.3f}  "
              f"3D-rep {rf[when]['repeatability_3d']:.3f}  #kp {h['mean_keypoints']:.0f}")
    if "after_on_tum" in rf:
        h = rf["after_on_tum"]
        print(f"after, on TUM pairs: repeat. {h['repeatability']:.3f}  "
              f"H-acc {h['homography_acc']:.3f}")
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "results.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(results, indent=2))
    os.replace(tmp, path)
    print(f"\nwrote {path} ({results['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
