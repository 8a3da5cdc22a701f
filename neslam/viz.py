"""Colour-mapped images of scalar maps (depth, uncertainty) for PNG output."""

from __future__ import annotations

import cv2
import numpy as np


def colorize(x: np.ndarray, vmin: float, vmax: float, valid: np.ndarray | None = None,
             cmap: int = cv2.COLORMAP_TURBO) -> np.ndarray:
    """``(H, W)`` scalar image -> ``(H, W, 3)`` uint8 BGR colour map; invalid pixels black."""
    x = np.nan_to_num(np.asarray(x, dtype=np.float64), nan=vmin)
    span = max(vmax - vmin, 1e-9)
    u8 = (np.clip((x - vmin) / span, 0, 1) * 255).astype(np.uint8)
    out = cv2.applyColorMap(u8, cmap)
    if valid is not None:
        out[~valid] = 0
    return out


def encode_png(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()
