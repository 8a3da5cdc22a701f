"""``neslam train depth``: train the depth completion network on synthetic rooms, and on
real recordings against their TSDF pseudo-GT depth (``--real DIR``).

Example (the command behind the shipped weights is recorded in
``neslam/weights/depth_completion.md``)::

    neslam train depth --out neslam/weights/depth_completion.pt --time-limit 20
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from neslam.errors import ConfigError
from neslam.nets.depth_completion import WIDTHS, DepthCompletionNet, DepthNetConfig, gaussian_nll
from neslam.nets.depth_data import (
    TRAIN_SEED0,
    VAL_SEED0,
    batch_tensors,
    completion_errors,
    load_bank,
    load_real_banks,
    make_real_sample,
    make_sample,
    noise_for,
    summarize_errors,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="runs/depth_completion/depth_completion.pt",
                        help="weight file to write (atomically)")
    parser.add_argument("--cache", default="runs/depth_data", help="rendered-frame cache")
    parser.add_argument("--width", default="small", choices=sorted(WIDTHS))
    parser.add_argument("--train-scenes", type=int, default=16)
    parser.add_argument("--val-scenes", type=int, default=2)
    parser.add_argument("--views", type=int, default=40, help="views per scene")
    parser.add_argument("--crop", default="160x120", help="training crop WxH")
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--iters", type=int, default=4000)
    parser.add_argument("--time-limit", type=float, default=20.0,
                        help="minutes of training (the LR schedule follows whichever of "
                             "iters / time runs out first)")
    parser.add_argument("--lr", type=float, default=2e-3)
    parser.add_argument("--iterations", type=int, default=6, help="NLSPN steps")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--val-every", type=int, default=500)
    parser.add_argument("--missing-weight", type=float, default=0.0,
                        help="extra weight of the NLL on pixels whose input depth is missing "
                             "(hole filling; 0 = every valid target pixel counts the same)")
    parser.add_argument("--l1-weight", type=float, default=0.0,
                        help="weight of the depth's L1 (cm) beside the NLL (holes weighted by "
                             "--missing-weight too)")
    parser.add_argument("--freeze-bn", action="store_true",
                        help="batch norms keep --init's running statistics (fine-tuning)")
    parser.add_argument("--real", action="append", default=[], metavar="DIR",
                        help="a real recording with ground-truth poses (repeatable): its frames "
                             "train on TSDF-fused pseudo-GT depth (neslam.nets.pseudo_depth)")
    parser.add_argument("--real-frac", type=float, default=0.5,
                        help="share of each batch drawn from the real frames")
    parser.add_argument("--real-val-frac", type=float, default=0.15,
                        help="last share of each real recording held out for validation")
    parser.add_argument("--pgt-cache", default="runs/pseudo_depth", help="pseudo-GT cache")
    parser.add_argument("--init", default=None,
                        help="start from this weight file (fine-tuning); its config wins")
    parser.add_argument("--base-fill", default=None, choices=("pyramid", "nearest", "telea"),
                        help="classical hole fill the depth head corrects (default: --init's, "
                             "else pyramid)")
    parser.add_argument("--calibrate", default="nll", choices=("nll", "coverage"),
                        help="how the final std_scale is fitted on the validation frames: "
                             "minimal Gaussian NLL, or shares within S / 2S nearest 68 / 95 %%")


def _crop(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError("crop", f"expected WxH, got {text!r}") from None
    if w < 16 or h < 16:
        raise ConfigError("crop", f"must be at least 16x16, got {text!r}")
    return w, h


def _check(args) -> None:
    for name in ("train_scenes", "val_scenes", "views", "batch", "threads"):
        if getattr(args, name) < 1:
            raise ConfigError(name.replace("_", "-"), f"must be >= 1, got {getattr(args, name)}")
    if args.iters < (0 if args.init else 1):
        raise ConfigError("iters", f"must be >= 1 (0 only with --init: calibrate it), "
                                   f"got {args.iters}")
    if not (math.isfinite(args.lr) and args.lr > 0):
        raise ConfigError("lr", f"must be > 0, got {args.lr}")
    for name in ("missing_weight", "l1_weight"):
        v = getattr(args, name, 0.0)
        if not (math.isfinite(v) and v >= 0):
            raise ConfigError(name.replace("_", "-"), f"must be >= 0, got {v}")
    if not 0.0 <= args.real_frac <= 1.0:
        raise ConfigError("real-frac", f"must be in [0, 1], got {args.real_frac}")
    if not 0.0 <= args.real_val_frac < 1.0:
        raise ConfigError("real-val-frac", f"must be in [0, 1), got {args.real_val_frac}")
    if not args.time_limit > 0:
        raise ConfigError("time-limit", f"must be > 0, got {args.time_limit}")


def validation_set(bank, seed: int = 12345) -> list:
    """Fixed noisy full frames of the held-out bank (half "default", half "heavy")."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(len(bank)):
        params = noise_for(rng, presets=("default", "heavy")[i % 2:i % 2 + 1],
                           scale_range=(1.0, 1.0))
        out.append(make_sample(bank.color[i], bank.depth[i], rng, None, False, params))
    return out


@torch.no_grad()
def _outputs(net: DepthCompletionNet, samples):
    """The net's outputs on each full frame of ``samples`` in eval mode (its mode is put
    back after), as ``(out, noisy (H, W) numpy, target (1, 1, H, W) tensor)``."""
    was = net.training
    net.eval()
    try:
        for color, noisy, clean in samples:
            rgb, d, gt = batch_tensors([(color, noisy, clean)])
            yield net(rgb, d), noisy, gt
    finally:
        net.train(was)


def evaluate(net: DepthCompletionNet, samples) -> dict:
    """Pooled :func:`summarize_errors` of the net on full frames (eval mode)."""
    return summarize_errors([
        completion_errors(out["depth"][0, 0].numpy(), out["std"][0, 0].numpy(), noisy,
                          gt[0, 0].numpy())
        for out, noisy, gt in _outputs(net, samples)])


def normalised_errors(net: DepthCompletionNet, samples) -> np.ndarray:
    """``|D - D_gt| / S`` of the net on every target pixel of ``samples``, flattened."""
    parts = [((out["depth"] - gt)[gt > 0].abs() / out["std"][gt > 0]).double().numpy()
             for out, _, gt in _outputs(net, samples)]
    return np.concatenate(parts) if parts else np.zeros(0)


def fit_std_scale(net: DepthCompletionNet, samples) -> float:
    """Factor ``c`` minimising the Gaussian NLL of ``c * S`` on held-out frames.

    For fixed D the NLL ``log(c^2 S^2) + e^2 / (c^2 S^2)`` is minimal at
    ``c^2 = mean(e^2 / S^2)`` (a one-parameter temperature scaling of the uncertainty).
    """
    r = normalised_errors(net, samples)
    return math.sqrt(float(np.mean(r ** 2))) if len(r) else 1.0


def coverage_scale(groups, targets=((1.0, 0.68), (2.0, 0.95))) -> float:
    """Factor ``c`` whose ``c * S`` puts the shares of ``|e| / S`` within ``k c`` nearest the
    Gaussian ``targets`` (least squares, each group weighing the same).

    ``groups``: arrays of normalised errors, e.g. one per kind of validation data. Errors
    heavier-tailed than a Gaussian cannot meet 68 % and 95 % at once; the NLL-optimal scale
    (:func:`fit_std_scale`) then settles near 85 / 96 %, this one near 70 / 90 %.
    """
    groups = [np.sort(np.asarray(g, np.float64)) for g in groups if len(g)]
    if not groups:
        return 1.0
    cs = np.geomspace(0.05, 20.0, 1201)  # 0.5 % steps
    cost = np.zeros_like(cs)
    for g in groups:
        for k, share in targets:
            cost += (np.searchsorted(g, k * cs) / len(g) - share) ** 2
    return float(cs[int(np.argmin(cost))])


def train_mode(net: torch.nn.Module, freeze_bn: bool = False) -> None:
    """``net.train()``; with ``freeze_bn`` its batch norms stay in eval mode: they normalise
    with the running statistics they start with, as at inference, instead of those of a
    4-crop batch whose mix of real and synthetic frames changes every step."""
    net.train()
    if freeze_bn:
        for m in net.modules():
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                m.eval()


def depth_l1_cm(depth: torch.Tensor, target: torch.Tensor,
                mask: torch.Tensor | None = None) -> torch.Tensor:
    """Mean ``|D - D_gt|`` in centimetres over valid target pixels (as :func:`gaussian_nll`)."""
    valid = torch.isfinite(target) & (target > 0)
    if mask is not None:
        valid &= mask.to(torch.bool)
    err = (depth - torch.where(valid, target, depth.detach())).abs() * valid
    return 100.0 * err.sum() / valid.sum().clamp_min(1)


def completion_loss(out: dict, noisy: torch.Tensor, clean: torch.Tensor,
                    missing_weight: float = 0.0, l1_weight: float = 0.0) -> torch.Tensor:
    """Training loss: NLL of the refined ``(D, S)`` plus half that of ``(D_ini, S_ini)``.

    With ``missing_weight > 0`` the pixels whose input was missing (``noisy <= 0``) add
    ``missing_weight`` times their own mean NLL. They are 7-20 % of a frame, so in the plain
    mean the net can settle for hole fills barely better than nearest-neighbour.
    ``l1_weight`` adds that times the depth's L1 in cm (holes weighted as in the NLL): the
    NLL's pull on D is ``e / S^2``, so where the fill is far off the net can buy a large S
    instead of a better D; the L1 term pulls D by the same amount whatever S is.
    """
    missing = ~(noisy > 0)
    loss = 0.0
    for d_key, s_key, w in (("depth", "std", 1.0), ("depth_init", "std_init", 0.5)):
        term = gaussian_nll(out[d_key], out[s_key], clean)
        if missing_weight > 0:
            term = term + missing_weight * gaussian_nll(out[d_key], out[s_key], clean, missing)
        if l1_weight > 0:
            l1 = depth_l1_cm(out[d_key], clean)
            if missing_weight > 0:
                l1 = l1 + missing_weight * depth_l1_cm(out[d_key], clean, missing)
            term = term + l1_weight * l1
        loss = loss + w * term
    return loss


def _command(argv: list[str]) -> str:
    """The command line as ``neslam train depth ...`` (global flags such as ``-q`` dropped)."""
    for i in range(1, len(argv) - 1):
        if argv[i:i + 2] == ["train", "depth"]:
            return "neslam train depth " + " ".join(shlex.quote(a) for a in argv[i + 2:])
    return " ".join(shlex.quote(a) for a in argv)


def train(args) -> dict:
    _check(args)
    crop = _crop(args.crop)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    train_bank = load_bank(range(TRAIN_SEED0, TRAIN_SEED0 + args.train_scenes), args.views,
                           cache_dir=args.cache)
    val_bank = load_bank(range(VAL_SEED0, VAL_SEED0 + args.val_scenes), max(args.views // 4, 2),
                         cache_dir=args.cache)
    val = validation_set(val_bank)
    real_train, real_val = load_real_banks(args.real, args.pgt_cache, args.real_val_frac)
    real_frac = args.real_frac if real_train is not None else 0.0
    real_val_samples = [] if real_val is None else [
        make_real_sample(real_val.color[i], real_val.raw[i], real_val.target[i], rng, None, False)
        for i in range(len(real_val))]
    t_data = time.perf_counter() - t0

    def validate() -> dict:
        m = evaluate(net, val)
        if real_val_samples:
            m.update({f"real_{k}": v for k, v in evaluate(net, real_val_samples).items()})
        return m

    if args.init:
        net = DepthCompletionNet.from_pretrained(args.init).train()
        if args.base_fill:  # the weights carry over; the head learns to correct the new fill
            net.cfg.base_fill = args.base_fill
    else:
        net = DepthCompletionNet(DepthNetConfig(width=args.width, iterations=args.iterations,
                                                base_fill=args.base_fill or "pyramid"))
    opt = torch.optim.AdamW(net.parameters(), lr=args.lr, weight_decay=1e-4)
    budget = args.time_limit * 60.0
    t1 = time.perf_counter()
    history, n_iters = [], 0
    bar = tqdm(range(args.iters), desc="train depth", unit="it")
    for it in bar:
        progress = max(it / args.iters, (time.perf_counter() - t1) / budget)
        if progress >= 1.0:
            break
        for g in opt.param_groups:  # warm-up then cosine decay on the progress fraction
            g["lr"] = args.lr * min(1.0, (it + 1) / 100) * 0.5 * (1 + math.cos(math.pi * progress))
        samples = []
        for _ in range(args.batch):
            if rng.random() < real_frac:
                i = int(rng.integers(0, len(real_train)))
                samples.append(make_real_sample(real_train.color[i], real_train.raw[i],
                                                real_train.target[i], rng, crop))
            else:
                i = int(rng.integers(0, len(train_bank)))
                samples.append(make_sample(train_bank.color[i], train_bank.depth[i], rng, crop))
        rgb, noisy, clean = batch_tensors(samples)
        train_mode(net, args.freeze_bn)
        out = net(rgb, noisy)
        loss = completion_loss(out, noisy, clean, args.missing_weight,
                               args.l1_weight)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 5.0)
        opt.step()
        n_iters = it + 1
        if it % 20 == 0:
            bar.set_postfix(loss=f"{loss.item():.3f}")
        if (it + 1) % args.val_every == 0:
            m = validate()
            history.append({"iter": it + 1, "loss": loss.item(), **m})
            tqdm.write(f"iter {it + 1}: " + json.dumps({k: round(v, 4) for k, v in m.items()}))
    bar.close()
    t_train = time.perf_counter() - t1
    # fitted on the validation frames (synthetic scenes and the held-out end of each real
    # recording); the benchmark scenes (seeds 950..) and recordings stay unseen
    before = validate()
    if args.calibrate == "coverage":
        groups = [normalised_errors(net, v) for v in (val, real_val_samples) if v]
        net.cfg.std_scale *= coverage_scale(groups)
    else:
        net.cfg.std_scale *= fit_std_scale(net, val + real_val_samples)
    final = {"iter": n_iters, **validate()}
    meta = {
        "command": _command(sys.argv),
        "args": {k: v for k, v in vars(args).items() if not k.startswith("_")},
        "train_seeds": [TRAIN_SEED0, TRAIN_SEED0 + args.train_scenes - 1],
        "val_seeds": [VAL_SEED0, VAL_SEED0 + args.val_scenes - 1],
        "init": args.init, "init_meta": getattr(net, "meta", None) if args.init else None,
        "iters_done": n_iters, "data_s": t_data, "train_s": t_train,
        "real": [str(d) for d in args.real], "real_train_frames": len(real_train or []),
        "real_val_frames": len(real_val_samples),
        "threads": args.threads, "calibrate": args.calibrate,
        "validation_before_std_scale": before, "validation": final,
        "std_scale": net.cfg.std_scale, "history": history,
    }
    # plain JSON types only: the weight file must load with torch.load(weights_only=True)
    meta = json.loads(json.dumps(meta, default=float))
    from neslam.io_utils import atomic_torch_save

    atomic_torch_save(net.checkpoint(meta), Path(args.out))
    return meta


def main(args) -> int:
    meta = train(args)
    print(json.dumps({"out": args.out, "iters": meta["iters_done"],
                      "train_min": round(meta["train_s"] / 60, 1),
                      **{k: round(v, 4) for k, v in meta["validation"].items()}}, indent=1))
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(p)
    sys.exit(main(p.parse_args()))
