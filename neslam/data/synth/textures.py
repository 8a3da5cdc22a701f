"""Procedural (and optional photo) textures for the synthetic room.

Every texture is a tileable ``(S, S, 3)`` float32 RGB image in [0, 1] drawn from a
``numpy.random.Generator``, so a scene is a pure function of its seed. Texture kinds are
chosen to give both smooth intensity gradients (photometric tracking) and corners
(keypoint tracking): multi-octave value noise, checkers, tiles, wood grain, posters.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from neslam.errors import DataError

TEXTURE_SIZE = 256


def value_noise(rng: np.random.Generator, size: int, base_cells: int = 4, octaves: int = 5,
                persistence: float = 0.55, channels: int = 1) -> np.ndarray:
    """Tileable multi-octave value noise ``(size, size, channels)`` with zero mean, ~unit std."""
    out = np.zeros((size, size, channels), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        cells = min(base_cells * 2**o, size)
        grid = rng.standard_normal((cells, cells, channels)).astype(np.float32)
        # Resizing a 3x3 tiling and keeping the middle makes the octave wrap seamlessly.
        big = cv2.resize(np.tile(grid, (3, 3, 1)), (3 * size, 3 * size),
                         interpolation=cv2.INTER_CUBIC)
        out += amp * big.reshape(3 * size, 3 * size, channels)[size:2 * size, size:2 * size]
        total += amp**2
        amp *= persistence
    return out / np.sqrt(total)


def _palette(rng: np.random.Generator, n: int, sat: float = 0.6, val=(0.35, 0.9)) -> np.ndarray:
    """``n`` random RGB colours ``(n, 3)`` via HSV so they stay saturated but not garish."""
    hsv = np.stack([rng.uniform(0, 180, n), np.full(n, 255 * sat) * rng.uniform(0.5, 1.0, n),
                    255 * rng.uniform(*val, n)], -1).astype(np.uint8)[None]
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0].astype(np.float32) / 255.0


def _mix(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0, 1)[..., None] if t.ndim == 2 else np.clip(t, 0, 1)
    return a * (1 - t) + b * t


def noise_texture(rng, size=TEXTURE_SIZE, contrast=0.35, cells=4) -> np.ndarray:
    """Two-colour blend driven by value noise (plaster, fabric, painted surfaces)."""
    c = _palette(rng, 2)
    n = value_noise(rng, size, base_cells=cells)[..., 0]
    img = _mix(c[0], c[1], 0.5 + contrast * n)
    # Fine speckle so that even a bare patch has gradients to track photometrically.
    return img + 0.07 * value_noise(rng, size, base_cells=32, octaves=3, channels=3)


def checker_texture(rng, size=TEXTURE_SIZE) -> np.ndarray:
    cells = int(rng.choice([4, 8]))
    c = _palette(rng, 2, val=(0.2, 0.95))
    i, j = np.meshgrid(np.arange(size), np.arange(size), indexing="ij")
    k = ((i * cells // size) + (j * cells // size)) % 2
    img = np.where(k[..., None] == 1, c[0], c[1])
    return img + 0.05 * value_noise(rng, size, base_cells=8, channels=3)


def tile_texture(rng, size=TEXTURE_SIZE) -> np.ndarray:
    """Floor tiles: per-tile colour jitter, dark grout lines."""
    cells = int(rng.choice([4, 8]))
    c = _palette(rng, 1, sat=0.3, val=(0.5, 0.85))[0]
    jitter = rng.uniform(-0.12, 0.12, (cells, cells, 1)).astype(np.float32)
    tiles = np.kron(jitter, np.ones((size // cells, size // cells, 1), np.float32))
    img = c + tiles + 0.06 * value_noise(rng, size, base_cells=8, channels=1)
    line = np.zeros((size, size), bool)
    w = max(size // 96, 1)
    for k in range(cells):
        s = k * size // cells
        line[s:s + w, :] = True
        line[:, s:s + w] = True
    img[line] = 0.25 * c
    return img


def wood_texture(rng, size=TEXTURE_SIZE) -> np.ndarray:
    """Rings along one axis, warped by noise."""
    c = _palette(rng, 2, sat=0.6, val=(0.3, 0.75))
    c[:, 0] = np.maximum(c[:, 0], c[:, 1])  # wood is warm: red >= green
    x = np.linspace(0, 1, size, endpoint=False)[None, :]
    warp = value_noise(rng, size, base_cells=2, octaves=3)[..., 0]
    rings = 0.5 + 0.5 * np.sin(2 * np.pi * (int(rng.integers(3, 8)) * x + 0.6 * warp))
    img = _mix(c[0], c[1], rings)
    return img + 0.05 * value_noise(rng, size, base_cells=32, octaves=2, channels=3)


def poster_texture(rng, size=TEXTURE_SIZE) -> np.ndarray:
    """Random rectangles, discs, lines and a frame: many corners and strong edges."""
    bg = _palette(rng, 1, val=(0.6, 0.95))[0]
    img = np.ascontiguousarray(np.broadcast_to(bg, (size, size, 3)), np.float32).copy()
    for _ in range(int(rng.integers(10, 20))):
        col = tuple(float(v) for v in _palette(rng, 1, sat=0.9, val=(0.1, 0.95))[0])
        kind = rng.integers(3)
        p = rng.integers(0, size, 2)
        q = rng.integers(size // 16, size // 3, 2)
        if kind == 0:
            cv2.rectangle(img, tuple(int(v) for v in p), tuple(int(v) for v in p + q), col, -1)
        elif kind == 1:
            cv2.circle(img, tuple(int(v) for v in p), int(q[0] // 2), col, -1, cv2.LINE_AA)
        else:
            cv2.line(img, tuple(int(v) for v in p), tuple(int(v) for v in p + q - size // 6),
                     col, int(rng.integers(2, 6)), cv2.LINE_AA)
    cv2.rectangle(img, (0, 0), (size - 1, size - 1), (0.1, 0.1, 0.1), max(size // 32, 1))
    return img


def wallpaper_texture(rng, size=TEXTURE_SIZE) -> np.ndarray:
    """Light noise background with a jittered grid of dark and light motifs, so that even a
    bare wall has corners."""
    bg = _palette(rng, 2, sat=0.35, val=(0.6, 0.95))
    img = _mix(bg[0], bg[1], 0.5 + 0.3 * value_noise(rng, size, base_cells=4)[..., 0])
    img = np.ascontiguousarray(img + 0.06 * value_noise(rng, size, 32, 3, channels=3))
    cells = int(rng.choice([4, 6, 8]))
    dark = _palette(rng, 1, sat=0.8, val=(0.1, 0.3))[0]
    light = _palette(rng, 1, sat=0.6, val=(0.85, 1.0))[0]
    step = size / cells
    r = max(int(step / 5), 1)
    for i in range(cells):
        for j in range(cells):
            cx = int(j * step + step / 2 + rng.uniform(-step / 6, step / 6))
            cy = int(i * step + step / 2 + rng.uniform(-step / 6, step / 6))
            col = tuple(float(v) for v in (dark if (i + j) % 2 else light * 0.5 + dark * 0.5))
            shape = rng.integers(3)
            if shape == 0:
                cv2.circle(img, (cx, cy), r, col, -1, cv2.LINE_AA)
            elif shape == 1:
                cv2.rectangle(img, (cx - r, cy - r), (cx + r, cy + r), col, -1)
            else:
                tri = np.array([[cx - r, cy + r], [cx + r, cy + r], [cx, cy - r]], np.int32)
                cv2.fillPoly(img, [tri], col, cv2.LINE_AA)
    return img


def photo_texture(rng, photos: list[Path], size=TEXTURE_SIZE) -> np.ndarray:
    """A random square crop of one photo, resized to ``size``."""
    path = photos[int(rng.integers(len(photos)))]
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise DataError("cannot read texture photo", path)
    h, w = img.shape[:2]
    s = max(int(rng.integers(min(h, w) // 2, min(h, w) + 1)), 1)
    y, x = int(rng.integers(0, h - s + 1)), int(rng.integers(0, w - s + 1))
    crop = cv2.resize(img[y:y + s, x:x + s], (size, size), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(crop, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0


PROCEDURAL = {
    "noise": noise_texture,
    "checker": checker_texture,
    "tiles": tile_texture,
    "wood": wood_texture,
    "poster": poster_texture,
    "wallpaper": wallpaper_texture,
}


def find_photos(photo_dir: str | Path | None) -> list[Path]:
    """Sorted PNG/JPG files of ``photo_dir``; empty if it is None or absent."""
    if photo_dir is None or not Path(photo_dir).is_dir():
        return []
    return sorted(p for p in Path(photo_dir).iterdir() if p.suffix.lower() in (".png", ".jpg"))


def make_texture(kind: str, rng: np.random.Generator, photos: list[Path],
                 size: int = TEXTURE_SIZE) -> np.ndarray:
    """One texture of ``kind`` (a PROCEDURAL key or ``"photo"``, which falls back to poster).

    A light blur keeps texels from aliasing into single-pixel speckle when seen from afar.
    """
    if kind == "photo":
        img = photo_texture(rng, photos, size) if photos else poster_texture(rng, size)
    else:
        img = PROCEDURAL[kind](rng, size)
    img = np.clip(img, 0, 1).astype(np.float32)
    pad = 4  # blur a wrapped copy (cv2 has no BORDER_WRAP for filters) so tiles stay seamless
    big = cv2.GaussianBlur(np.pad(img, ((pad, pad), (pad, pad), (0, 0)), mode="wrap"), (0, 0), 0.7)
    return np.ascontiguousarray(big[pad:-pad, pad:-pad])
