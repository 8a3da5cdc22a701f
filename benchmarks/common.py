"""Pieces the benchmark scripts share."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def synthetic_room(out: Path, n_frames: int) -> Path:
    """The seed-0 320x240 synthetic room of ``n_frames`` under ``out``, generated once and
    reused by later invocations with the same ``out``."""
    from neslam.data.synth import generate

    room = Path(out) / f"room{n_frames}"
    if not (room / "rgb.txt").is_file():
        generate(room, n_frames=n_frames, width=320, height=240, seed=0, noise="default",
                 overwrite=True)
    return room


def mean_std(values: list) -> tuple[float, float]:
    """Mean and sample std (0 for one value, NaN for none) of the finite numbers in
    ``values``."""
    v = np.asarray([x for x in values if isinstance(x, (int, float)) and np.isfinite(x)],
                   dtype=float)
    if not len(v):
        return float("nan"), float("nan")
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0
