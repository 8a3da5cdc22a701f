"""Replica scenes in the NICE-SLAM layout.

``results/frame%06d.jpg`` colour, ``results/depth%06d.png`` 16-bit depth (metres =
value / 6553.5), ``traj.txt`` with one camera-to-world matrix per line (16 numbers, row
major, OpenCV camera frame: NICE-SLAM flips y/z *after* reading it, so the file itself
is OpenCV). Intrinsics: ``cam_params.json`` (the Replica release's ``{"camera": {w, h,
fx, fy, cx, cy, scale}}``) in the scene folder or its parent, else ``intrinsics.json``,
else the ``replica`` preset. Timestamps are frame number / 30.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from neslam.data.frame import RGBDDataset, RGBDFrame
from neslam.data.io import (
    check_same_size,
    read_color,
    read_depth,
    read_intrinsics_json,
    read_matrix_rows,
)
from neslam.errors import DataError
from neslam.geometry.camera import Intrinsics, preset

REPLICA_DEPTH_SCALE = 6553.5
REPLICA_FPS = 30.0


def read_matrix_trajectory(path: str | Path) -> np.ndarray:
    """``(N, 4, 4)`` poses from a file of 16-number lines; DataError with file:line for a
    line of another length or a non-finite value."""
    rows = read_matrix_rows(path)
    for lineno, vals in rows:
        if len(vals) != 16:
            raise DataError(f"expected 16 numbers (a 4x4 pose), got {len(vals)}", path, lineno)
        if not np.isfinite(vals).all():
            raise DataError("non-finite value (NaN/inf) in pose", path, lineno)
    return np.array([v for _, v in rows], dtype=np.float64).reshape(-1, 4, 4)


def read_cam_params(path: Path) -> tuple[Intrinsics, float]:
    """Intrinsics and depth scale from a Replica ``cam_params.json``."""
    try:
        with open(path, encoding="utf-8") as f:
            cam = json.load(f)["camera"]
        intr = Intrinsics(float(cam["fx"]), float(cam["fy"]), float(cam["cx"]),
                          float(cam["cy"]), int(cam["w"]), int(cam["h"]))
        scale = float(cam.get("scale", REPLICA_DEPTH_SCALE))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DataError(f"not valid JSON ({e})", path) from None
    except KeyError as e:
        raise DataError(f"missing field {e} (need camera.w, h, fx, fy, cx, cy)", path) from None
    except (TypeError, ValueError) as e:
        raise DataError(f"bad camera value: {e}", path) from None
    return intr, scale


class ReplicaDataset(RGBDDataset):
    """A Replica scene folder (NICE-SLAM layout, see the module docstring)."""

    name = "replica"

    def __init__(self, root, resolution=None, stride=1, max_frames=None,
                 depth_scale: float | None = None):
        super().__init__(root, resolution, stride, max_frames)
        root = self.root
        if not root.is_dir():
            raise DataError("dataset folder not found", root)
        results = root / "results"
        if not results.is_dir():
            raise DataError("no results/ folder (frame%06d.jpg, depth%06d.png)", root)
        self.native_intrinsics, scale = self._camera(root)
        self.depth_scale = float(depth_scale if depth_scale is not None else scale)

        frames = {}
        for p in results.iterdir():
            m = re.fullmatch(r"frame(\d+)\.(jpg|jpeg|png)", p.name)
            if m:
                frames[int(m.group(1))] = p
        if not frames:
            raise DataError("no frame*.jpg colour images", results)
        poses = read_matrix_trajectory(root / "traj.txt")
        numbers = sorted(frames)
        if len(poses) < numbers[-1] + 1:
            raise DataError(f"{len(poses)} poses but results/ has frame{numbers[-1]:06d}",
                            root / "traj.txt")
        items = []
        for n in numbers:
            depth = results / f"depth{n:06d}.png"
            if not depth.is_file():
                raise DataError(f"depth image for {frames[n].name} not found", depth)
            items.append((n, frames[n], depth, poses[n]))
        self._items = items
        self._finalize()

    @staticmethod
    def _camera(root: Path) -> tuple[Intrinsics, float]:
        for p in (root / "cam_params.json", root.parent / "cam_params.json"):
            if p.is_file():
                return read_cam_params(p)
        if (root / "intrinsics.json").is_file():
            intr, extras = read_intrinsics_json(root / "intrinsics.json")
            return intr, float(extras.get("depth_scale", REPLICA_DEPTH_SCALE))
        return preset("replica"), REPLICA_DEPTH_SCALE

    def timestamps(self) -> np.ndarray:
        return np.array([n / REPLICA_FPS for n, *_ in self._items], dtype=np.float64)

    def gt_poses(self) -> np.ndarray:
        return np.stack([pose for *_, pose in self._items])

    def file_checks(self):
        """The images of the selected frames, for :func:`neslam.data.preflight.preflight`."""
        from neslam.data.preflight import FileCheck

        size = (self.native_intrinsics.width, self.native_intrinsics.height)
        for k, (_, color_path, depth_path, _) in enumerate(self._items):
            yield FileCheck(color_path, "colour", size, index=k)
            yield FileCheck(depth_path, "depth", size, index=k)

    def _load(self, item, index: int) -> RGBDFrame:
        n, color_path, depth_path, pose = item
        intr = self.native_intrinsics
        color = read_color(color_path)
        if color.shape[:2] != (intr.height, intr.width):
            raise DataError(f"colour image is {color.shape[1]}x{color.shape[0]}, camera is "
                            f"{intr.width}x{intr.height}; add a cam_params.json", color_path)
        depth = read_depth(depth_path, self.depth_scale)
        check_same_size(depth, depth_path, color, color_path)
        return RGBDFrame(color=color, depth=depth, intrinsics=intr, pose=pose.copy(),
                         timestamp=n / REPLICA_FPS, index=index)
