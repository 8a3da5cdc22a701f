"""Training and validation data for the depth network: synthetic rooms, re-noised on the fly.

Clean depth and colour are ray-cast once per (scene seed, view) with the synthetic-room
renderer and cached as ``.npz``; every training sample then draws fresh sensor noise with
:func:`neslam.data.synth.add_depth_noise` (the same model the synthetic sequences use), so
the network never sees the same corruption twice. Augmentations: random crop, horizontal
flip, brightness/contrast jitter, noise preset and noise-scale jitter.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from neslam.errors import DataError, ShapeError
from neslam.io_utils import atomic_savez
from neslam.logs import progress_bar

# training and held-out scenes never share a seed
TRAIN_SEED0, VAL_SEED0 = 100, 900


@dataclass
class FrameBank:
    """Clean frames ``color (N, H, W, 3)`` float32 [0, 1], ``depth (N, H, W)`` metres."""

    color: np.ndarray
    depth: np.ndarray
    seeds: np.ndarray  # (N,) scene seed of each frame

    def __post_init__(self) -> None:
        n = len(self.depth)
        if self.color.shape[:3] != self.depth.shape or len(self.seeds) != n:
            raise ShapeError(f"color {self.color.shape} / depth {self.depth.shape} / "
                             f"seeds {self.seeds.shape} do not match")

    def __len__(self) -> int:
        return len(self.depth)


def render_scene(seed: int, n_views: int, width: int = 320, height: int = 240,
                 path_len: int = 600) -> tuple[np.ndarray, np.ndarray]:
    """Clean colour ``(V, H, W, 3)`` and depth ``(V, H, W)`` of ``n_views`` views spread
    evenly along the synthetic room's camera loop (seeded exactly as ``synth.generate``)."""
    from neslam.data.synth import Renderer, build_room, camera_path
    from neslam.data.synth.generator import default_photo_dir
    from neslam.geometry import preset

    room = build_room(seed, default_photo_dir())
    intr = preset("tum_fr1").without_distortion().resize(width, height)
    render = Renderer(room, intr)
    poses = camera_path(path_len, np.random.default_rng([seed, 1]), room.room_min, room.room_max)
    idx = np.linspace(0, path_len - 1, n_views).round().astype(int)
    out = [render(poses[i]) for i in idx]
    color = np.stack([o["color"] for o in out]).astype(np.float32)
    depth = np.stack([o["depth"] for o in out]).astype(np.float32)
    return color, depth


def load_bank(seeds, n_views: int, width: int = 320, height: int = 240,
              cache_dir: str | Path | None = None, progress: bool = True) -> FrameBank:
    """Frames of every scene seed, rendered once and cached as ``cache_dir/s{seed}_...npz``."""
    colors, depths, tags = [], [], []
    for seed in progress_bar(list(seeds), desc="render scenes", unit="scene", disable=not progress):
        cached = None
        if cache_dir is not None:
            cached = Path(cache_dir) / f"s{seed}_v{n_views}_{width}x{height}.npz"
        if cached is not None and cached.is_file():
            try:
                with np.load(cached) as z:
                    color, depth = z["color"].astype(np.float32), z["depth"]
            except (OSError, KeyError, ValueError) as e:
                raise DataError(f"corrupt frame cache ({e}); delete it to re-render",
                                cached) from None
        else:
            color, depth = render_scene(seed, n_views, width, height)
            if cached is not None:
                atomic_savez(cached, color=color.astype(np.float16), depth=depth)
        colors.append(color)
        depths.append(depth)
        tags.append(np.full(len(depth), seed))
    return FrameBank(np.concatenate(colors), np.concatenate(depths), np.concatenate(tags))


def noise_for(rng: np.random.Generator, presets=("default", "heavy"),
              scale_range=(0.5, 1.5)):
    """A jittered noise model: a random preset with its std scaled by U(scale_range)."""
    from neslam.data.synth import NOISE_PRESETS

    p = NOISE_PRESETS[presets[int(rng.integers(len(presets)))]]
    return replace(p, noise_scale=p.noise_scale * float(rng.uniform(*scale_range)))


def make_sample(color: np.ndarray, clean: np.ndarray, rng: np.random.Generator,
                crop: tuple[int, int] | None = None, augment: bool = True,
                params=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One ``(color (H, W, 3), noisy (H, W), clean (H, W))`` training triple.

    The noise is drawn on the full frame (holes and edge drop-outs have their real size)
    before cropping; ``crop = (width, height)``.
    """
    from neslam.data.synth import add_depth_noise

    params = params if params is not None else noise_for(rng)
    noisy = add_depth_noise(clean, rng, params)
    return _crop_and_jitter(color, noisy, clean, rng, crop, augment)


def _crop_and_jitter(color, depth, target, rng: np.random.Generator, crop, augment: bool):
    """The same random ``crop = (width, height)`` of all three, then (``augment``) a random
    horizontal flip of all three and a brightness / contrast jitter of ``color``."""
    if crop is not None:
        cw, ch = crop
        H, W = depth.shape
        y = int(rng.integers(0, H - ch + 1))
        x = int(rng.integers(0, W - cw + 1))
        color, depth, target = (a[y:y + ch, x:x + cw] for a in (color, depth, target))
    if augment:
        if rng.random() < 0.5:
            color, depth, target = (a[:, ::-1] for a in (color, depth, target))
        gain, bias = rng.uniform(0.7, 1.3), rng.uniform(-0.1, 0.1)
        color = np.clip(color * gain + bias, 0.0, 1.0)
    return (np.ascontiguousarray(color, dtype=np.float32),
            np.ascontiguousarray(depth, dtype=np.float32),
            np.ascontiguousarray(target, dtype=np.float32))


@dataclass
class RealBank:
    """Real frames: ``color (N, H, W, 3)`` [0, 1], sensor ``raw (N, H, W)`` and pseudo-GT
    ``target (N, H, W)`` metres (0 = not a target; :mod:`neslam.nets.pseudo_depth`)."""

    color: np.ndarray
    raw: np.ndarray
    target: np.ndarray

    def __post_init__(self) -> None:
        if not (self.color.shape[:3] == self.raw.shape == self.target.shape):
            raise ShapeError(f"color {self.color.shape} / raw {self.raw.shape} / target "
                             f"{self.target.shape} do not match")

    def __len__(self) -> int:
        return len(self.raw)


def load_real_banks(dirs, cache_dir, val_frac: float = 0.15,
                    progress: bool = True) -> tuple[RealBank | None, RealBank | None]:
    """Pseudo-GT banks of the recordings ``dirs``: the first ``1 - val_frac`` of each one's
    frames for training, the rest (a disjoint later stretch) for validation."""
    from neslam.nets.pseudo_depth import load_or_make, target_depth

    parts = {"train": [], "val": []}
    for d in dirs:
        z = load_or_make(d, cache_dir, progress=progress)
        target = target_depth(z)
        n = len(target)
        cut = n - max(1, int(round(val_frac * n))) if val_frac > 0 else n
        if cut < 1:
            raise DataError(f"too few frames ({n}) to split off {val_frac:.0%} for validation", d)
        for name, sl in (("train", slice(0, cut)), ("val", slice(cut, n))):
            if sl.stop > sl.start:
                parts[name].append((z["color"][sl], z["raw"][sl], target[sl]))

    def bank(items):
        if not items:
            return None
        return RealBank(*(np.concatenate([it[k] for it in items]) for k in range(3)))

    return bank(parts["train"]), bank(parts["val"])


def make_real_sample(color: np.ndarray, raw: np.ndarray, target: np.ndarray,
                     rng: np.random.Generator, crop: tuple[int, int] | None = None,
                     augment: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One ``(color, input depth, target)`` triple of a real frame: the sensor's own noise
    and holes are the corruption, so none is added; crop / flip / jitter as :func:`make_sample`."""
    color = np.asarray(color, dtype=np.float32)
    raw = np.where(np.isfinite(raw) & (raw > 0), raw, 0.0)
    return _crop_and_jitter(color, raw, target, rng, crop, augment)


def batch_tensors(samples) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`make_sample` triples -> ``rgb (B, 3, H, W)``, ``noisy, clean (B, 1, H, W)``."""
    rgb = torch.from_numpy(np.stack([s[0] for s in samples])).permute(0, 3, 1, 2)
    noisy = torch.from_numpy(np.stack([s[1] for s in samples]))[:, None]
    clean = torch.from_numpy(np.stack([s[2] for s in samples]))[:, None]
    return rgb.contiguous(), noisy, clean


def completion_errors(pred: np.ndarray, std: np.ndarray, noisy: np.ndarray,
                      clean: np.ndarray) -> dict:
    """Per-pixel error sums of one frame (all ``(H, W)`` metres), split by input validity.

    Returns sums and counts so several frames pool exactly; see :func:`summarize_errors`.
    """
    gt = clean > 0
    measured = gt & (noisy > 0)
    missing = gt & ~(noisy > 0)
    err = np.abs(pred - clean)
    raw = np.abs(noisy - clean)
    out = {"n_valid": int(measured.sum()), "n_missing": int(missing.sum()), "n_gt": int(gt.sum())}
    for name, m in (("valid", measured), ("missing", missing)):
        out[f"abs_{name}"] = float(err[m].sum())
        out[f"sq_{name}"] = float((err[m] ** 2).sum())
    out["raw_abs_valid"] = float(raw[measured].sum())
    out["raw_sq_valid"] = float((raw[measured] ** 2).sum())
    out["in_1s"] = int((err[gt] < std[gt]).sum())
    out["in_2s"] = int((err[gt] < 2 * std[gt]).sum())
    return out


def summarize_errors(parts: list[dict]) -> dict:
    """Pool :func:`completion_errors` of several frames into MAE / RMSE (cm) and coverage."""
    tot = {k: sum(p[k] for p in parts) for k in parts[0]}
    nv, nm, ng = max(tot["n_valid"], 1), max(tot["n_missing"], 1), max(tot["n_gt"], 1)
    out = {
        "mae_valid_cm": 100 * tot["abs_valid"] / nv,
        "rmse_valid_cm": 100 * np.sqrt(tot["sq_valid"] / nv),
        "raw_mae_valid_cm": 100 * tot["raw_abs_valid"] / nv,
        "raw_rmse_valid_cm": 100 * np.sqrt(tot["raw_sq_valid"] / nv),
        "mae_missing_cm": 100 * tot["abs_missing"] / nm,
        "rmse_missing_cm": 100 * np.sqrt(tot["sq_missing"] / nm),
        "frac_within_1s": tot["in_1s"] / ng,
        "frac_within_2s": tot["in_2s"] / ng,
        "missing_fraction": tot["n_missing"] / ng,
        "n_frames": len(parts),
    }
    return {k: float(v) if k != "n_frames" else v for k, v in out.items()}
