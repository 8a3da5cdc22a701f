"""``neslam train keypoints``: MagicPoint pretraining + homographic-adaptation fine-tuning.

Stage 1 (MagicPoint) trains the detector on procedural shapes with exact corners.
Stage 2 labels real-looking frames (synthetic rooms + TUM training frames) with
homographic adaptation of the stage-1 detector, then fine-tunes detector + descriptor on
random crops and their random homographic warps (detector CE on both + descriptor hinge).
Frames held out for the benchmark: TUM index >= ``--tum-train`` and synthetic seed != the
training seed.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from neslam.errors import ConfigError, DataError
from neslam.geometry import warp_homography
from neslam.logs import progress_bar
from neslam.nets.homographies import (
    homographic_adaptation,
    inside_image,
    sample_homography,
    warp_points,
)
from neslam.nets.keypoint_losses import cell_mask, descriptor_loss, detector_loss
from neslam.nets.keypoint_net import (
    WEIGHTS,
    KeypointNet,
    KeypointNetConfig,
    keypoint_map_to_labels,
    to_gray,
    topk_keypoints,
)
from neslam.nets.synthetic_shapes import points_to_map, sample_batch


def add_arguments(parser: argparse.ArgumentParser) -> None:
    a = parser.add_argument
    a("--out", type=Path, default=Path("runs/train/keypoint_net.pt"),
      help=f"weights file to write (the shipped one is {WEIGHTS}: name it to replace it)")
    a("--seed", type=int, default=0)
    a("--threads", type=int, default=1,
      help="1 is fastest on a shared CPU: more threads spin against other processes")
    a("--width", type=float, default=1.0, help="channel width multiplier")
    a("--stage1-iters", type=int, default=3000)
    a("--stage1-batch", type=int, default=16)
    a("--stage1-size", type=int, nargs=2, default=(80, 96), metavar=("H", "W"))
    a("--stage2-iters", type=int, default=1200)
    a("--stage2-batch", type=int, default=4, help="image pairs per step")
    a("--crop", type=int, nargs=2, default=(96, 128), metavar=("H", "W"))
    a("--frame-size", type=int, nargs=2, default=(120, 160), metavar=("H", "W"))
    a("--tum", type=Path, default=None,
      help="a TUM sequence whose frames join stage 2 (the shipped net: tum_fr1_rpy_200)")
    a("--tum-train", type=int, default=140, help="TUM frames [0, N) used for training")
    a("--tum-step", type=int, default=4)
    a("--synth-frames", type=int, default=25, help="synthetic-room training frames (0 = none)")
    a("--synth-seed", type=int, default=0)
    a("--ha-homographies", type=int, default=8)
    a("--label-threshold", type=float, default=0.003,
      help="pseudo-label threshold on the aggregated heatmap")
    a("--label-k", type=int, default=120, help="pseudo labels per frame (best first)")
    a("--save-stage1", type=Path, default=None, help="also write the MagicPoint weights here")
    a("--lr", type=float, default=2e-3)
    a("--desc-weight", type=float, default=1.0)
    a("--init", type=Path, default=None, help="start from these weights (skips stage 1)")


def _check(args) -> None:
    for f in ("stage1_iters", "stage2_iters", "stage1_batch", "stage2_batch", "threads"):
        if getattr(args, f) < 0 or (f.endswith(("batch", "threads")) and getattr(args, f) < 1):
            raise ConfigError(f, f"must be positive, got {getattr(args, f)}")
    for f in ("stage1_size", "crop", "frame_size"):
        h, w = getattr(args, f)
        if h % 8 or w % 8 or h < 16 or w < 16:
            raise ConfigError(f, f"must be multiples of 8 and >= 16, got {h}x{w}")
    if args.crop[0] > args.frame_size[0] or args.crop[1] > args.frame_size[1]:
        raise ConfigError("crop", f"{args.crop} larger than frame size {args.frame_size}")


def train_magicpoint(net, iters, batch, size, lr, rng, log) -> list[float]:
    """Stage 1: detector CE on synthetic shapes. Returns the per-step losses."""
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, max(iters, 1), eta_min=lr * 0.05)
    gen = torch.Generator().manual_seed(int(rng.integers(2**31)))
    net.train()
    losses = []
    for _ in progress_bar(range(iters), desc="magicpoint", unit="step", mininterval=5):
        img, kmap = sample_batch(rng, batch, *size)
        labels = keypoint_map_to_labels(kmap, gen)
        loss = detector_loss(net(img)["logits"], labels)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        losses.append(loss.item())
    log["stage1_loss_first50"] = float(np.mean(losses[:50])) if losses else None
    log["stage1_loss_last50"] = float(np.mean(losses[-50:])) if losses else None
    return losses


def load_training_frames(args) -> list[np.ndarray]:
    """Grey frames ``(H, W)`` float32 at ``--frame-size`` for stage 2."""
    import cv2

    from neslam.data.io import read_color

    H, W = args.frame_size
    frames = []
    rgb = None
    if args.tum is not None:
        rgb = Path(args.tum) / "rgb"
        if not rgb.is_dir():
            raise DataError("no rgb/ folder: not a TUM sequence", args.tum)
    if rgb is not None:
        files = sorted(rgb.glob("*.png"))[: args.tum_train: args.tum_step]
        for f in files:
            c = cv2.resize(read_color(f), (W, H), interpolation=cv2.INTER_AREA)
            frames.append(to_gray(c)[0, 0].numpy())
    if args.synth_frames > 0:
        try:
            from neslam.data.synth.camera_path import camera_path
            from neslam.data.synth.render import Renderer
            from neslam.data.synth.scene import build_room
            from neslam.geometry import preset
        except ImportError as e:  # synthetic rooms not part of this build
            print(f"train keypoints: no synthetic rooms ({e}); TUM frames only")
        else:
            room = build_room(args.synth_seed, rgb)
            intr = preset("tum_fr1").without_distortion().resize(W, H)
            render = Renderer(room, intr)
            poses = camera_path(args.synth_frames * 3, np.random.default_rng([args.synth_seed, 1]),
                                room.room_min, room.room_max)[::3]
            for T in progress_bar(poses, desc="render rooms", unit="frame", mininterval=5):
                frames.append(to_gray(render(T)["color"])[0, 0].numpy())
    if not frames:
        raise DataError("no training frames for stage 2 (no TUM rgb/ and no synthetic rooms)",
                        args.tum)
    return frames


def pseudo_labels(net, frames, n_h, rng, k=120, threshold=0.003) -> list[np.ndarray]:
    """Homographic-adaptation keypoints of each frame, as ``(N, 2)`` uv arrays.

    Averaging over warps lowers peak values (a corner fires at slightly different cells in
    each copy), so the threshold is far below a single-image detection threshold and the
    count is capped instead.
    """
    out = []
    for f in progress_bar(frames, desc="homographic adaptation", unit="frame", mininterval=5):
        heat = homographic_adaptation(net, torch.from_numpy(f)[None, None], n_h, rng)
        uv, _ = topk_keypoints(heat, k=k, threshold=threshold, nms_radius=4, border=4)[0]
        out.append(uv.numpy())
    return out


def _pair(frame, pts, crop, rng):
    """A random crop, its random warp, their keypoint maps, validity and the homography."""
    H, W = frame.shape
    ch, cw = crop
    y0, x0 = int(rng.integers(0, H - ch + 1)), int(rng.integers(0, W - cw + 1))
    a = frame[y0:y0 + ch, x0:x0 + cw]
    pa = pts - [x0, y0]
    pa = pa[(pa[:, 0] >= 0) & (pa[:, 0] <= cw - 1) & (pa[:, 1] >= 0) & (pa[:, 1] <= ch - 1)]
    Hab = sample_homography(rng, ch, cw)
    pb = warp_points(torch.from_numpy(pa).double(), Hab).numpy() if len(pa) else pa
    pb = pb[inside_image(torch.from_numpy(pb), ch, cw).numpy()] if len(pb) else pb
    return a, points_to_map(pa, ch, cw), points_to_map(pb, ch, cw), Hab


def finetune(net, frames, labels, args, rng, log) -> list[float]:
    """Stage 2: detector CE on both images of a pair + descriptor hinge loss."""
    opt = torch.optim.Adam(net.parameters(), lr=args.lr * 0.25)
    gen = torch.Generator().manual_seed(int(rng.integers(2**31)))
    net.train()
    losses = []
    for _ in progress_bar(range(args.stage2_iters), desc="finetune", unit="step", mininterval=5):
        A, MA, MB, Hs = [], [], [], []
        for _ in range(args.stage2_batch):
            i = int(rng.integers(len(frames)))
            a, ma, mb, Hab = _pair(frames[i], labels[i], args.crop, rng)
            A.append(a)
            MA.append(ma)
            MB.append(mb)
            Hs.append(Hab)
        A = torch.from_numpy(np.stack(A))[:, None]
        Hs = torch.stack(Hs).float()
        B, valid = warp_homography(A, Hs)
        # photometric jitter on the warped copy so the pair is not pixel-identical
        B = (B * torch.empty(len(A), 1, 1, 1).uniform_(0.8, 1.2, generator=gen)
             + torch.empty(len(A), 1, 1, 1).uniform_(-0.1, 0.1, generator=gen)).clamp(0, 1)
        out = net(torch.cat([A, B]))
        la = keypoint_map_to_labels(torch.from_numpy(np.stack(MA)), gen)
        lb = keypoint_map_to_labels(torch.from_numpy(np.stack(MB)), gen)
        vb = cell_mask(valid)
        n = len(A)
        loss_det = detector_loss(out["logits"][:n], la) + detector_loss(out["logits"][n:], lb, vb)
        loss_desc = descriptor_loss(out["desc"][:n], out["desc"][n:], Hs, vb)
        loss = loss_det + args.desc_weight * loss_desc
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    log["stage2_loss_first50"] = float(np.mean(losses[:50])) if losses else None
    log["stage2_loss_last50"] = float(np.mean(losses[-50:])) if losses else None
    return losses


def main(args: argparse.Namespace) -> int:
    _check(args)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    log = {"args": {k: str(v) for k, v in vars(args).items() if not k.startswith("_")}}
    t0 = time.perf_counter()
    if args.init is not None:
        net = KeypointNet.load(args.init)
    else:
        net = KeypointNet(KeypointNetConfig.scaled(args.width))
        train_magicpoint(net, args.stage1_iters, args.stage1_batch, tuple(args.stage1_size),
                         args.lr, rng, log)
    log["stage1_s"] = time.perf_counter() - t0
    if args.save_stage1 is not None:
        net.eval()
        net.save(args.save_stage1, meta=dict(log))
    if args.stage2_iters > 0:
        t1 = time.perf_counter()
        frames = load_training_frames(args)
        labels = pseudo_labels(net, frames, args.ha_homographies, rng, args.label_k,
                               args.label_threshold)
        log["stage2_frames"] = len(frames)
        log["stage2_mean_labels_per_frame"] = float(np.mean([len(x) for x in labels]))
        log["stage2_label_s"] = time.perf_counter() - t1
        finetune(net, frames, labels, args, rng, log)
        log["stage2_s"] = time.perf_counter() - t1
    log["total_s"] = time.perf_counter() - t0
    net.eval()
    net.save(args.out, meta=log)
    side = Path(args.out).with_suffix(".train.json")
    tmp = side.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(log, indent=2))
    tmp.replace(side)
    print(json.dumps({k: v for k, v in log.items() if k != "args"}, indent=2))
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(p)
    raise SystemExit(main(p.parse_args()))
