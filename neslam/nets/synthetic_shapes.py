"""Procedural MagicPoint training set: simple shapes with known corners.

Each sample is one grey image in [0, 1] and the ``(N, 2)`` ``(u, v)`` pixel positions of its
corners: line end points, polygon / cube / star vertices, checkerboard grid corners.
Ellipses are drawn too and have none, so the detector learns that curvature alone is not a
corner. A smooth random background, Gaussian blur and pixel noise follow the SuperPoint
recipe at a CPU-friendly scale. Everything is driven by a ``numpy.random.Generator``.
"""

from __future__ import annotations

import cv2
import numpy as np
import torch

PRIMITIVES = ("lines", "polygon", "multi_polygon", "cube", "checkerboard", "star", "ellipses")


def _background(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    coarse = rng.uniform(0, 1, (max(2, h // 24), max(2, w // 24))).astype(np.float32)
    bg = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
    level, spread = rng.uniform(0.2, 0.8), rng.uniform(0.05, 0.25)
    return np.clip(level + spread * (bg - 0.5), 0, 1)


def _contrast_color(rng: np.random.Generator, bg_level: float, min_diff: float = 0.25) -> float:
    for _ in range(20):
        c = rng.uniform(0, 1)
        if abs(c - bg_level) >= min_diff:
            return float(c)
    return float(1.0 - bg_level)


def _pts(p) -> np.ndarray:
    return np.round(np.asarray(p, dtype=np.float64)).astype(np.int32)


def _convex_polygon(rng, h, w, center=None, rmax=None) -> np.ndarray:
    n = int(rng.integers(3, 6))
    rmax = rmax or min(h, w) * rng.uniform(0.2, 0.4)
    c = center if center is not None else rng.uniform([0.25 * w, 0.25 * h], [0.75 * w, 0.75 * h])
    # well-separated sorted angles keep the polygon convex with clearly visible vertices
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    for _ in range(50):
        gaps = np.diff(np.concatenate([ang, ang[:1] + 2 * np.pi]))
        if gaps.min() > 0.5 and gaps.max() < np.pi * 0.95:
            break
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    r = rmax * rng.uniform(0.7, 1.0, n)
    return _pts(np.stack([c[0] + r * np.cos(ang), c[1] + r * np.sin(ang)], 1))


def draw_lines(img, rng) -> np.ndarray:
    h, w = img.shape
    pts = []
    bg = float(img.mean())
    for _ in range(int(rng.integers(1, 5))):
        a = _pts(rng.uniform([0, 0], [w, h]))
        for _ in range(20):
            b = _pts(rng.uniform([0, 0], [w, h]))
            if np.linalg.norm(b - a) > 0.25 * min(h, w):
                break
        cv2.line(img, tuple(map(int, a)), tuple(map(int, b)), _contrast_color(rng, bg),
                 int(rng.integers(1, 4)), cv2.LINE_8)
        pts += [a, b]
    return np.array(pts, dtype=np.float64)


def draw_polygon(img, rng) -> np.ndarray:
    h, w = img.shape
    poly = _convex_polygon(rng, h, w)
    cv2.fillPoly(img, [poly], _contrast_color(rng, float(img.mean())))
    return poly.astype(np.float64)


def draw_multi_polygon(img, rng) -> np.ndarray:
    h, w = img.shape
    pts, occupied = [], np.zeros_like(img, dtype=np.uint8)
    bg = float(img.mean())
    for _ in range(int(rng.integers(2, 5))):
        poly = _convex_polygon(rng, h, w, rng.uniform([0.1 * w, 0.1 * h], [0.9 * w, 0.9 * h]),
                               min(h, w) * rng.uniform(0.08, 0.2))
        m = np.zeros_like(occupied)
        cv2.fillPoly(m, [poly], 1)
        # a shape overlapping an earlier one would hide its corners: skip it
        if (cv2.dilate(m, np.ones((5, 5), np.uint8)) & occupied).any():
            continue
        occupied |= m
        cv2.fillPoly(img, [poly], _contrast_color(rng, bg))
        pts.append(poly)
    return np.concatenate(pts).astype(np.float64) if pts else np.zeros((0, 2))


def draw_cube(img, rng) -> np.ndarray:
    h, w = img.shape
    s = min(h, w) * rng.uniform(0.15, 0.3)
    base = rng.uniform(0, 2 * np.pi)
    angs = base + np.array([0, 2 * np.pi / 3, 4 * np.pi / 3]) + rng.uniform(-0.3, 0.3, 3)
    e = np.stack([np.cos(angs), np.sin(angs)], 1) * s * rng.uniform(0.6, 1.1, (3, 1))
    o = rng.uniform([0.35 * w, 0.35 * h], [0.65 * w, 0.65 * h])
    faces = [(0, 1), (1, 2), (2, 0)]
    colors = rng.permutation(np.linspace(0.1, 0.9, 3) + rng.uniform(-0.08, 0.08))
    for (i, j), col in zip(faces, colors):
        quad = _pts([o, o + e[i], o + e[i] + e[j], o + e[j]])
        cv2.fillPoly(img, [quad], float(np.clip(col, 0, 1)))
    verts = [o] + [o + e[i] for i in range(3)] + [o + e[i] + e[j] for i, j in faces]
    return _pts(verts).astype(np.float64)


def draw_checkerboard(img, rng) -> np.ndarray:
    h, w = img.shape
    rows, cols = int(rng.integers(3, 6)), int(rng.integers(3, 6))
    size = min(h / (rows + 2), w / (cols + 2)) * rng.uniform(0.8, 1.0)
    gx, gy = np.meshgrid(np.arange(cols + 1), np.arange(rows + 1))
    grid = np.stack([gx, gy], -1).reshape(-1, 2) * size
    grid -= grid.mean(0)
    th = rng.uniform(-0.6, 0.6)
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    shear = np.array([[1.0, rng.uniform(-0.2, 0.2)], [0.0, rng.uniform(0.8, 1.2)]])
    pts = grid @ (R @ shear).T + np.array([w / 2, h / 2]) + rng.uniform(-0.05, 0.05, 2) * [w, h]
    P = pts.reshape(rows + 1, cols + 1, 2)
    c0 = _contrast_color(rng, 0.5, 0.0)
    c1 = float(np.clip(1.0 - c0 + rng.uniform(-0.1, 0.1), 0, 1))
    if abs(c1 - c0) < 0.3:
        c1 = 1.0 if c0 < 0.5 else 0.0
    for r in range(rows):
        for c in range(cols):
            quad = _pts([P[r, c], P[r, c + 1], P[r + 1, c + 1], P[r + 1, c]])
            cv2.fillConvexPoly(img, quad, c0 if (r + c) % 2 == 0 else c1)
    return _pts(pts).astype(np.float64)


def draw_star(img, rng) -> np.ndarray:
    h, w = img.shape
    n = int(rng.integers(3, 6))
    c = rng.uniform([0.3 * w, 0.3 * h], [0.7 * w, 0.7 * h])
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    r = min(h, w) * rng.uniform(0.2, 0.4, n)
    tips = np.stack([c[0] + r * np.cos(ang), c[1] + r * np.sin(ang)], 1)
    col = _contrast_color(rng, float(img.mean()))
    for t in tips:
        cv2.line(img, tuple(map(int, _pts(c))), tuple(map(int, _pts(t))), col,
                 int(rng.integers(1, 4)), cv2.LINE_8)
    return _pts(np.vstack([c[None], tips])).astype(np.float64)


def draw_ellipses(img, rng) -> np.ndarray:
    h, w = img.shape
    bg = float(img.mean())
    for _ in range(int(rng.integers(1, 5))):
        c = _pts(rng.uniform([0, 0], [w, h]))
        ax = _pts(rng.uniform(0.05, 0.2, 2) * min(h, w))
        cv2.ellipse(img, tuple(map(int, c)), tuple(map(int, ax)), float(rng.uniform(0, 180)),
                    0, 360, _contrast_color(rng, bg), -1)
    return np.zeros((0, 2))


def _visible(img: np.ndarray, pts: np.ndarray, min_contrast: float = 0.05) -> np.ndarray:
    """Drop corners with a flat neighbourhood: a shape drawn in the colour of what lies
    under it (background or a distractor) has no visible corner there."""
    if len(pts) == 0:
        return pts
    h, w = img.shape
    keep = []
    for u, v in np.round(pts).astype(int):
        patch = img[max(0, v - 2):v + 3, max(0, u - 2):u + 3]
        keep.append(patch.size > 0 and float(patch.max() - patch.min()) > min_contrast)
    return pts[np.array(keep)]


_DRAW = {
    "lines": draw_lines, "polygon": draw_polygon, "multi_polygon": draw_multi_polygon,
    "cube": draw_cube, "checkerboard": draw_checkerboard, "star": draw_star,
    "ellipses": draw_ellipses,
}


def sample_shape(
    rng: np.random.Generator,
    height: int = 120,
    width: int = 160,
    primitive: str | None = None,
    noise: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """One image ``(H, W)`` float32 in [0, 1] and its corners ``(N, 2)`` (u, v) inside it."""
    name = primitive or PRIMITIVES[int(rng.integers(len(PRIMITIVES)))]
    if name not in _DRAW:
        raise ValueError(f"unknown primitive '{name}', known: {PRIMITIVES}")
    img = _background(rng, height, width)
    if name not in ("ellipses", "checkerboard") and rng.uniform() < 0.3:
        # distractor blobs under the shape: curved edges that must not fire
        draw_ellipses(img, rng)
    pts = _DRAW[name](img, rng)
    pts = _visible(img, pts)
    if noise:
        k = int(rng.choice([0, 3, 5]))
        if k:
            img = cv2.GaussianBlur(img, (k, k), 0)
        img = img + rng.normal(0, rng.uniform(0, 0.04), img.shape).astype(np.float32)
    img = np.clip(img, 0, 1).astype(np.float32)
    inside = (pts[:, 0] >= 0) & (pts[:, 0] <= width - 1) & (pts[:, 1] >= 0) & (
        pts[:, 1] <= height - 1)
    return img, np.unique(pts[inside], axis=0) if inside.any() else np.zeros((0, 2))


def points_to_map(pts: np.ndarray, height: int, width: int) -> np.ndarray:
    """Corner list ``(N, 2)`` to a binary keypoint map ``(H, W)`` (rounded to pixels)."""
    m = np.zeros((height, width), dtype=np.float32)
    if len(pts):
        p = np.round(pts).astype(int)
        ok = (p[:, 0] >= 0) & (p[:, 0] < width) & (p[:, 1] >= 0) & (p[:, 1] < height)
        m[p[ok, 1], p[ok, 0]] = 1.0
    return m


def sample_batch(
    rng: np.random.Generator, n: int, height: int = 120, width: int = 160
) -> tuple[torch.Tensor, torch.Tensor]:
    """``n`` samples as ``images (n, 1, H, W)`` and binary keypoint maps ``(n, H, W)``."""
    imgs, maps = [], []
    for _ in range(n):
        img, pts = sample_shape(rng, height, width)
        imgs.append(img)
        maps.append(points_to_map(pts, height, width))
    return torch.from_numpy(np.stack(imgs))[:, None], torch.from_numpy(np.stack(maps))
