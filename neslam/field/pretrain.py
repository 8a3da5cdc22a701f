"""Pretraining of the geometry decoders on analytic SDFs of procedural rooms.

Each training room gets its own coarse / mid / fine grids; the three decoders are shared, so
they learn a decoding that works for any grid. Only the decoder weights are saved. The
fitting error is then measured the way SLAM uses the decoders: on held-out rooms, with the
decoders frozen and only fresh grids optimised.

Wired by the lead as ``neslam train decoders`` (``add_arguments`` / ``main``).
"""

from __future__ import annotations

import dataclasses
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from neslam.errors import ConfigError
from neslam.field.analytic import random_room, training_samples
from neslam.field.config import FieldConfig
from neslam.field.decoders import build_geometry_decoders
from neslam.field.field import NeuralField, default_weights_path
from neslam.io_utils import atomic_torch_save
from neslam.logs import progress_bar

NEAR_SURFACE = 0.05  # metres: the band the fitting error is reported on


def make_rooms(n: int, seed: int, cfg: FieldConfig, n_samples: int):
    """``n`` random rooms with their sample pools ``(x (M, 3), sdf (M,))``."""
    rng = np.random.default_rng(seed)
    gen = torch.Generator().manual_seed(seed)
    rooms = []
    for _ in range(n):
        room = random_room(rng)
        x, s = training_samples(room.sdf, room.bounds(), n_samples, cfg.truncation, gen)
        rooms.append({"room": room, "x": x, "sdf": s})
    return rooms


def room_field(room, cfg: FieldConfig, decoders: nn.ModuleDict, seed: int) -> NeuralField:
    """A field over ``room`` whose decoders are the shared ``decoders`` module."""
    field = NeuralField(dataclasses.replace(cfg, seed=seed), room.bounds(0.4))
    field.decoders = decoders
    return field


def sdf_losses(field: NeuralField, x: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """L1 of the coarse, mid and fine SDF; the fine term trains only the residual."""
    q = field.query(x, "fine")
    if field.cfg.sdf:
        crit = nn.functional.l1_loss
        fine = q["sdf_mid"].detach() + (q["sdf"] - q["sdf_mid"])
        return crit(q["sdf_coarse"], target) + crit(q["sdf_mid"], target) + crit(fine, target)
    # Occupancy variant: logits = -sdf keys, label 1 inside (target < 0).
    bce = nn.functional.binary_cross_entropy_with_logits
    label = (target < 0).float()
    fine = -(q["sdf_mid"].detach() + (q["sdf"] - q["sdf_mid"]))
    return bce(-q["sdf_coarse"], label) + bce(-q["sdf_mid"], label) + bce(fine, label)


def fit(fields, rooms, iters: int, batch: int, lr_grid: float, decoders=None, lr_dec=0.0,
        seed: int = 0, desc: str = "fit") -> list[float]:
    """Adam on every room's grids (and on ``decoders`` when ``lr_dec > 0``); loss history."""
    params = [{"params": [p for f in fields for p in f.grid_parameters("fine")]
               + [f.grids["coarse"].feat for f in fields], "lr": lr_grid}]
    if decoders is not None and lr_dec > 0:
        params.append({"params": list(decoders.parameters()), "lr": lr_dec})
    opt = torch.optim.Adam(params)
    sched = torch.optim.lr_scheduler.MultiStepLR(
        opt, [int(iters * 0.6), int(iters * 0.85)], gamma=0.3)
    gen = torch.Generator().manual_seed(seed)
    history = []
    for _ in progress_bar(range(iters), desc=desc, leave=False, file=sys.stderr):
        opt.zero_grad(set_to_none=True)
        loss = 0.0
        for f, r in zip(fields, rooms):
            idx = torch.randint(r["x"].shape[0], (batch,), generator=gen)
            loss = loss + sdf_losses(f, r["x"][idx], r["sdf"][idx])
        loss = loss / len(fields)
        loss.backward()
        opt.step()
        sched.step()
        history.append(float(loss.detach()))
    return history


@torch.no_grad()
def sdf_errors(fields, rooms) -> dict[str, float]:
    """MAE (cm) of the fine and mid SDF on each room's pool, near the surface and overall."""
    if not fields[0].cfg.sdf:
        return occupancy_errors(fields, rooms)
    err_f, err_m, near = [], [], []
    for f, r in zip(fields, rooms):
        q = f.query(r["x"], "fine")
        err_f.append((q["sdf"] - r["sdf"]).abs())
        err_m.append((q["sdf_mid"] - r["sdf"]).abs())
        near.append(r["sdf"].abs() < NEAR_SURFACE)
    ef, em, nr = torch.cat(err_f), torch.cat(err_m), torch.cat(near)
    return {"mae_near_cm": 100 * float(ef[nr].mean()),
            "mae_mid_near_cm": 100 * float(em[nr].mean()),
            "mae_all_cm": 100 * float(ef.mean()), "n_near": int(nr.sum())}


@torch.no_grad()
def occupancy_errors(fields, rooms) -> dict[str, float]:
    """Occupancy variant: inside/outside accuracy (%) of fine and mid, near and overall."""
    ok_f, ok_m, near = [], [], []
    for f, r in zip(fields, rooms):
        q = f.query(r["x"], "fine")
        inside = r["sdf"] < 0
        ok_f.append((q["occupancy"] > 0.5) == inside)
        ok_m.append((q["occupancy_mid"] > 0.5) == inside)
        near.append(r["sdf"].abs() < NEAR_SURFACE)
    of, om, nr = (torch.cat(v) for v in (ok_f, ok_m, near))
    return {"acc_near_pct": 100 * float(of[nr].float().mean()),
            "acc_mid_near_pct": 100 * float(om[nr].float().mean()),
            "acc_all_pct": 100 * float(of.float().mean()), "n_near": int(nr.sum())}


def heldout_error(decoders, cfg: FieldConfig, n_rooms: int, iters: int, batch: int,
                  lr_grid: float, seed: int, n_samples: int) -> dict[str, float]:
    """Fit fresh grids of unseen rooms with frozen decoders; error on separate samples."""
    rooms = make_rooms(n_rooms, seed, cfg, n_samples)
    fields = [room_field(r["room"], cfg, decoders, seed + i) for i, r in enumerate(rooms)]
    for p in decoders.parameters():
        p.requires_grad_(False)
    fit(fields, rooms, iters, batch, lr_grid, seed=seed, desc="held-out fit")
    gen = torch.Generator().manual_seed(seed + 999)
    test = []
    for r in rooms:
        x, s = training_samples(r["room"].sdf, r["room"].bounds(), n_samples // 2,
                                cfg.truncation, gen)
        test.append({"x": x, "sdf": s})
    return sdf_errors(fields, test)


def train(args) -> dict:
    # no detail hash: it would take up the residual the decoders are trained to read
    cfg = FieldConfig(sdf=not args.occupancy, detail_levels=0)
    torch.manual_seed(args.seed)
    decoders = build_geometry_decoders(cfg)
    t0 = time.time()
    rooms = make_rooms(args.scenes, args.seed, cfg, args.samples)
    fields = [room_field(r["room"], cfg, decoders, args.seed + i) for i, r in enumerate(rooms)]
    hist = fit(fields, rooms, args.iters, args.batch, args.lr_grid, decoders, args.lr_decoder,
               args.seed, "pretrain decoders")
    t_train = time.time() - t0
    train_err = sdf_errors(fields, rooms)
    t1 = time.time()
    held = heldout_error(decoders, cfg, args.eval_scenes, args.eval_iters, args.batch,
                         args.lr_grid, args.seed + 10_000, args.samples)
    if args.compare_random:
        # Same held-out fit with untrained decoders: what the pretraining buys.
        torch.manual_seed(args.seed + 1)
        held_random = heldout_error(build_geometry_decoders(cfg), cfg, args.eval_scenes,
                                    args.eval_iters, args.batch, args.lr_grid,
                                    args.seed + 10_000, args.samples)
    else:
        held_random = None
    meta = {
        "command": " ".join(sys.argv),
        # Plain types only, so the file loads with torch.load(weights_only=True).
        "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()
                 if not k.startswith("_") and not callable(v)},
        "train_seconds": round(t_train, 1), "heldout_seconds": round(time.time() - t1, 1),
        "final_train_loss": hist[-1] if hist else None, "train": train_err, "heldout": held,
        "heldout_random_decoders": held_random,
        "torch": str(torch.__version__), "machine": platform.machine(),
        "threads": torch.get_num_threads(),
    }
    blob = {"signature": cfg.decoder_signature(), "state_dict": decoders.state_dict(),
            "meta": meta}
    return blob


def add_arguments(parser) -> None:
    parser.add_argument("--out", type=Path, default=None,
                        help="weight file (default runs/train/<name>.pt; name the shipped "
                             "neslam/weights/ file to replace it)")
    parser.add_argument("--scenes", type=int, default=6, help="training rooms")
    parser.add_argument("--iters", type=int, default=800)
    parser.add_argument("--batch", type=int, default=2048, help="points per room per step")
    parser.add_argument("--samples", type=int, default=100_000, help="sample pool per room")
    parser.add_argument("--lr-grid", type=float, default=0.02)
    parser.add_argument("--lr-decoder", type=float, default=5e-3)
    parser.add_argument("--eval-scenes", type=int, default=2, help="held-out rooms")
    parser.add_argument("--eval-iters", type=int, default=300)
    parser.add_argument("--occupancy", action="store_true",
                        help="train the occupancy decoders of the 'w/o SDF' ablation")
    parser.add_argument("--compare-random", action="store_true",
                        help="also report the held-out error of untrained decoders")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0 = default)")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures here")


def main(args) -> int:
    for name in ("scenes", "iters", "batch", "samples", "eval_scenes"):
        if getattr(args, name) < 1:
            raise ConfigError(name, f"must be >= 1, got {getattr(args, name)}")
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    out = args.out or Path("runs/train") / default_weights_path(
        FieldConfig(sdf=not args.occupancy)).name
    blob = train(args)
    atomic_torch_save(blob, out)  # mode 0644: the file ships with the package
    keys = ("train_seconds", "heldout_seconds", "train", "heldout", "heldout_random_decoders")
    figures = {k: blob["meta"][k] for k in keys}
    print(json.dumps({"out": str(out), **figures}, indent=2, default=str))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(blob["meta"], indent=2, default=str))
    return 0


if __name__ == "__main__":
    import argparse

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(p)
    sys.exit(main(p.parse_args()))
