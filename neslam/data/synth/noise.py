"""Kinect-like depth noise: Gaussian noise growing with depth, missing pixels and holes.

:func:`add_depth_noise` is a pure function of (clean depth, generator, parameters), so the
depth-completion training can corrupt its own depth maps the same way the synthetic scenes
are corrupted.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

import cv2
import numpy as np

from neslam.errors import ConfigError, ShapeError


@dataclass(frozen=True)
class NoiseParams:
    """Depth noise model.

    Attributes:
        noise_scale: multiplies the Kinect std ``0.0012 + 0.0019 (z - 0.4)^2`` metres.
        missing_frac: probability that any pixel is dropped independently.
        n_holes: mean (Poisson) number of elliptic holes per frame.
        hole_radius: range of hole semi-axes as a fraction of the image diagonal.
        edge_jump: relative depth jump to a 4-neighbour that marks a depth discontinuity.
        edge_dilate: pixels by which discontinuities are grown before dropping.
        edge_drop: probability a discontinuity pixel is dropped.
        grazing_slope: relative depth change per pixel ``|grad z| / z`` above which the surface
            counts as seen at a grazing angle (0.02 at f = 260 px is about 79 degrees).
        grazing_drop: probability a grazing pixel is dropped.
        min_range, max_range: metres; outside, the sensor returns 0.
    """

    noise_scale: float = 1.0
    missing_frac: float = 0.02
    n_holes: float = 3.0
    hole_radius: tuple[float, float] = (0.015, 0.05)
    edge_jump: float = 0.05
    edge_dilate: int = 1
    edge_drop: float = 1.0
    grazing_slope: float = 0.02
    grazing_drop: float = 0.5
    min_range: float = 0.1
    max_range: float = 8.0

    def to_dict(self) -> dict:
        return asdict(self)


NOISE_PRESETS: dict[str, NoiseParams] = {
    "none": NoiseParams(noise_scale=0.0, missing_frac=0.0, n_holes=0.0, edge_drop=0.0,
                        grazing_drop=0.0),
    "default": NoiseParams(),
    "heavy": NoiseParams(noise_scale=3.0, missing_frac=0.08, n_holes=8.0,
                         hole_radius=(0.02, 0.06), edge_dilate=2, grazing_slope=0.012,
                         grazing_drop=0.8),
}


def noise_params(preset: str = "default", noise_scale: float = 1.0) -> NoiseParams:
    """The ``preset`` parameters with their noise std multiplied by ``noise_scale``."""
    if preset not in NOISE_PRESETS:
        raise ConfigError("noise", f"unknown preset '{preset}', known: {sorted(NOISE_PRESETS)}")
    if not (isinstance(noise_scale, (int, float)) and math.isfinite(noise_scale)
            and noise_scale >= 0):
        raise ConfigError("noise_scale", f"must be a finite number >= 0, got {noise_scale!r}")
    p = NOISE_PRESETS[preset]
    return replace(p, noise_scale=p.noise_scale * float(noise_scale))


def kinect_std(z: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """Per-pixel noise std (metres) at depth z (metres)."""
    return scale * (0.0012 + 0.0019 * (z - 0.4) ** 2)


def discontinuity_mask(depth: np.ndarray, rel_jump: float) -> np.ndarray:
    """Pixels ``(H, W)`` whose depth jumps by more than ``rel_jump`` (relative) to a
    4-neighbour, or that border a missing pixel."""
    z = depth.astype(np.float64)
    edge = np.zeros(z.shape, bool)
    for axis in (0, 1):
        a = np.take(z, range(0, z.shape[axis] - 1), axis)
        b = np.take(z, range(1, z.shape[axis]), axis)
        lo = np.minimum(a, b)
        jump = (np.abs(a - b) > rel_jump * np.maximum(lo, 1e-6)) | (lo <= 0)
        pad = [(0, 0), (0, 0)]
        pad[axis] = (0, 1)
        edge |= np.pad(jump, pad)
        pad[axis] = (1, 0)
        edge |= np.pad(jump, pad)
    return edge & (z > 0)


def grazing_mask(depth: np.ndarray, slope: float) -> np.ndarray:
    """Pixels where ``|grad z| / z > slope`` (central differences)."""
    z = depth.astype(np.float64)
    gy, gx = np.gradient(z)
    return (np.hypot(gx, gy) > slope * np.maximum(z, 1e-6)) & (z > 0)


def hole_mask(shape: tuple[int, int], rng: np.random.Generator, n_mean: float,
              radius: tuple[float, float]) -> np.ndarray:
    """Random filled ellipses ``(H, W)`` bool; their count is Poisson(n_mean)."""
    H, W = shape
    mask = np.zeros((H, W), np.uint8)
    diag = math.hypot(H, W)
    for _ in range(int(rng.poisson(n_mean)) if n_mean > 0 else 0):
        c = (int(rng.integers(0, W)), int(rng.integers(0, H)))
        ax = tuple(max(1, int(round(diag * rng.uniform(*radius)))) for _ in range(2))
        cv2.ellipse(mask, c, ax, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    return mask.astype(bool)


def add_depth_noise(depth: np.ndarray, rng: np.random.Generator,
                    params: NoiseParams = NoiseParams()) -> np.ndarray:
    """Corrupt clean depth ``(H, W)`` metres (0 = missing) into Kinect-like ``(H, W)`` float32.

    The drop masks are computed on the clean depth (as the sensor's failures depend on the
    true geometry); surviving pixels get Gaussian noise of std ``kinect_std(z)``.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ShapeError(f"depth must be (H, W), got {depth.shape}")
    if not np.isfinite(depth).all():
        raise ShapeError("depth has non-finite values")
    z = depth.astype(np.float64)
    valid = (z >= params.min_range) & (z <= params.max_range)
    drop = rng.random(z.shape) < params.missing_frac
    drop |= hole_mask(z.shape, rng, params.n_holes, params.hole_radius)
    edge = discontinuity_mask(z, params.edge_jump)
    if params.edge_dilate > 0:
        k = 2 * params.edge_dilate + 1
        edge = cv2.dilate(edge.astype(np.uint8), np.ones((k, k), np.uint8)).astype(bool)
    drop |= edge & (rng.random(z.shape) < params.edge_drop)
    drop |= grazing_mask(z, params.grazing_slope) & (rng.random(z.shape) < params.grazing_drop)
    noisy = z + rng.standard_normal(z.shape) * kinect_std(z, params.noise_scale)
    noisy[drop | ~valid | (noisy <= 0)] = 0.0
    return noisy.astype(np.float32)
