"""A smooth, hand-held-like camera loop inside the room.

The camera circles the room centre looking across it at the far side (so a loop sweeps
every wall, sees 2-3 m of depth, and the translation is sideways to the view, which gives
parallax), with slow sinusoidal
wobble in radius, height, look-at point and roll. Every term is low-frequency, so the
per-frame motion stays in the hand-held range (~1 cm, < 1 deg at 30 fps).
"""

from __future__ import annotations

import numpy as np

from neslam.errors import ConfigError
from neslam.geometry.pose import look_at


def _wobble(rng, i, amp, periods, n_terms=3):
    """Sum of ``n_terms`` sinusoids with random periods in ``periods`` (frames), peak ~amp."""
    out = np.zeros_like(i, dtype=float)
    for _ in range(n_terms):
        p, ph = rng.uniform(*periods), rng.uniform(0, 2 * np.pi)
        out += np.sin(2 * np.pi * i / p + ph)
    return amp * out / n_terms


def camera_path(n_frames: int, rng: np.random.Generator, room_min: np.ndarray,
                room_max: np.ndarray, radius: float = 0.6, height: float = 1.35,
                yaw_deg_per_frame: tuple[float, float] = (0.5, 0.75)) -> np.ndarray:
    """``(N, 4, 4)`` float64 camera-to-world poses.

    The yaw rate is chosen so that the loop closes over ``n_frames`` when that fits in
    ``yaw_deg_per_frame``; longer sequences go round more slowly, shorter ones see part of
    the room.
    """
    if n_frames < 1:
        raise ConfigError("frames", f"must be >= 1, got {n_frames}")
    centre = (room_min + room_max) / 2
    i = np.arange(n_frames, dtype=float)
    rate = np.radians(np.clip(360.0 / n_frames, *yaw_deg_per_frame))
    phi = rng.uniform(0, 2 * np.pi) + rng.choice([-1.0, 1.0]) * rate * i
    r = radius * (1 + _wobble(rng, i, 0.1, (250, 500)))
    eye = np.stack([centre[0] + r * np.cos(phi), centre[1] + r * np.sin(phi),
                    height + _wobble(rng, i, 0.08, (200, 400))], 1)
    eye += np.stack([_wobble(rng, i, 0.01, (60, 150)) for _ in range(3)], 1)

    theta = phi + np.pi + _wobble(rng, i, 0.25, (300, 600))
    reach = 0.5 * float(np.min(room_max[:2] - room_min[:2]))  # about at the walls
    target = np.stack([centre[0] + reach * np.cos(theta), centre[1] + reach * np.sin(theta),
                       1.05 + _wobble(rng, i, 0.25, (250, 500))], 1)
    roll = np.radians(3.0) * _wobble(rng, i, 1.0, (150, 300))
    return np.stack([look_at(e, t, a) for e, t, a in zip(eye, target, roll)])
