"""Pinhole camera intrinsics, presets and per-pixel rays.

Pixel convention (OpenCV): pixel (u, v) = (column, row) has its centre at integer
coordinates, so the image spans [-0.5, W - 0.5] x [-0.5, H - 0.5]. Resizing maps
u' = (u + 0.5) * s - 0.5, which is what ``cv2.resize`` does to pixel centres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import torch

from neslam.errors import ShapeError


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics with optional OpenCV distortion ``(k1, k2, p1, p2[, k3, ...])``."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist: tuple[float, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ShapeError(f"Intrinsics.{name} must be finite, got {v}")
        if self.fx <= 0 or self.fy <= 0:
            raise ShapeError(
                f"Intrinsics focal lengths must be > 0, got fx={self.fx}, fy={self.fy}"
            )
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise ShapeError(f"Intrinsics size must be > 0, got {self.width}x{self.height}")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        object.__setattr__(self, "dist", tuple(float(d) for d in self.dist))
        if not all(math.isfinite(d) for d in self.dist):
            raise ShapeError(f"Intrinsics.dist must be finite, got {self.dist}")

    # --- construction -------------------------------------------------------------------
    @classmethod
    def from_matrix(cls, K, width: int, height: int, dist=()) -> Intrinsics:
        """From a ``(3, 3)`` camera matrix (numpy or torch)."""
        K = np.asarray(K.detach().cpu() if torch.is_tensor(K) else K, dtype=np.float64)
        if K.shape != (3, 3):
            raise ShapeError(f"camera matrix must be (3, 3), got {K.shape}")
        return cls(K[0, 0], K[1, 1], K[0, 2], K[1, 2], width, height, tuple(dist))

    # --- matrices -----------------------------------------------------------------------
    def matrix(self) -> np.ndarray:
        """The ``(3, 3)`` camera matrix K as float64 numpy."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    def matrix_tensor(self, device=None, dtype=torch.float32) -> torch.Tensor:
        """The camera matrix as a ``(3, 3)`` tensor."""
        return torch.tensor(self.matrix(), device=device, dtype=dtype)

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)``."""
        return self.width, self.height

    @property
    def has_distortion(self) -> bool:
        return any(abs(d) > 0 for d in self.dist)

    # --- edits that keep K consistent -------------------------------------------------------
    def resize(self, width: int, height: int) -> Intrinsics:
        """Intrinsics of the image resized to ``width x height`` (as cv2.resize does)."""
        sx, sy = width / self.width, height / self.height
        return replace(
            self,
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
            width=width,
            height=height,
        )

    def scale(self, factor: float) -> Intrinsics:
        """Resize by one factor, rounding the size to whole pixels."""
        return self.resize(round(self.width * factor), round(self.height * factor))

    def crop(self, left: int, top: int, width: int, height: int) -> Intrinsics:
        """Intrinsics of the window ``[left, left + width) x [top, top + height)``."""
        if left < 0 or top < 0 or left + width > self.width or top + height > self.height:
            raise ShapeError(
                f"crop ({left}, {top}, {width}, {height}) outside {self.width}x{self.height}"
            )
        return replace(self, cx=self.cx - left, cy=self.cy - top, width=width, height=height)

    def subsample(self, step: int) -> Intrinsics:
        """Intrinsics of the pixel lattice ``(step u' + o, step v' + o)``, ``o = step // 2``.

        Unlike :meth:`resize` no pixel is interpolated: pixel ``(u', v')`` of the result is
        exactly pixel ``(step u' + o, step v' + o)`` of this camera, so an image of it is
        ``image[o::step, o::step]``.
        """
        step = int(step)
        if step < 1:
            raise ShapeError(f"subsample step must be an integer >= 1, got {step}")
        o = step // 2
        if o >= self.width or o >= self.height:
            raise ShapeError(f"subsample step {step} too large for {self.width}x{self.height}")
        return replace(self, fx=self.fx / step, fy=self.fy / step, cx=(self.cx - o) / step,
                       cy=(self.cy - o) / step, width=len(range(o, self.width, step)),
                       height=len(range(o, self.height, step)))

    def without_distortion(self) -> Intrinsics:
        return replace(self, dist=())


# Sources: TUM RGB-D "file formats" page (ROS default intrinsics of each Kinect),
# NICE-SLAM configs for Replica (1200x680) and ScanNet (640x480 depth intrinsics).
PRESETS: dict[str, Intrinsics] = {
    "tum_fr1": Intrinsics(517.3, 516.5, 318.6, 255.3, 640, 480,
                          (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)),
    "tum_fr2": Intrinsics(520.9, 521.0, 325.1, 249.7, 640, 480,
                          (0.2312, -0.7849, -0.0033, -0.0001, 0.9172)),
    "tum_fr3": Intrinsics(535.4, 539.2, 320.1, 247.6, 640, 480),
    "replica": Intrinsics(600.0, 600.0, 599.5, 339.5, 1200, 680),
    "scannet": Intrinsics(577.590698, 578.729797, 318.905426, 242.683609, 640, 480),
}


def preset(name: str) -> Intrinsics:
    """One of ``PRESETS``: ``tum_fr1``, ``tum_fr2``, ``tum_fr3``, ``replica``, ``scannet``."""
    try:
        return PRESETS[name]
    except KeyError:
        raise KeyError(f"unknown camera preset '{name}', known: {sorted(PRESETS)}") from None


def pixel_grid(height: int, width: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """Pixel centres ``(H, W, 2)`` as ``(u, v)`` = (column, row)."""
    v, u = torch.meshgrid(
        torch.arange(height, device=device, dtype=dtype),
        torch.arange(width, device=device, dtype=dtype),
        indexing="ij",
    )
    return torch.stack([u, v], dim=-1)


def ray_directions(intr: Intrinsics, device=None, dtype=torch.float32) -> torch.Tensor:
    """Camera-frame ray directions ``(H, W, 3)`` with z = 1 (so ray length t equals depth)."""
    uv = pixel_grid(intr.height, intr.width, device, dtype)
    x = (uv[..., 0] - intr.cx) / intr.fx
    y = (uv[..., 1] - intr.cy) / intr.fy
    return torch.stack([x, y, torch.ones_like(x)], dim=-1)


def undistort_maps(intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV remap tables that undistort an image of ``intr`` to the same K without distortion."""
    import cv2

    K = intr.matrix()
    d = np.asarray(intr.dist, dtype=np.float64)
    return cv2.initUndistortRectifyMap(K, d, None, K, (intr.width, intr.height), cv2.CV_32FC1)
