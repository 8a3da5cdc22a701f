"""ScanNet scenes as exported by its ``SensReader`` (the layout NICE-SLAM reads).

``color/<n>.jpg``, ``depth/<n>.png`` (16-bit, millimetres), ``pose/<n>.txt`` (4x4
camera-to-world, OpenCV camera frame; ScanNet writes ``-inf`` rows where tracking
failed, so such a frame has no pose), ``intrinsic/intrinsic_depth.txt`` (4x4 or 3x3). The
folder may also hold these under ``frames/``.

Depth and colour come from different cameras of different sizes; the depth intrinsics
describe the registered image at depth size, so colour is resized to the depth size and
the frames use the depth intrinsics. Without ``intrinsic_depth.txt`` the colour
intrinsics resized to depth size are used, else the ``scannet`` preset. Timestamps are
frame number / 30.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from neslam.data.frame import RGBDDataset, RGBDFrame
from neslam.data.io import read_color, read_depth, read_matrix
from neslam.errors import DataError
from neslam.geometry.camera import Intrinsics, preset

SCANNET_DEPTH_SCALE = 1000.0
SCANNET_FPS = 30.0


def scannet_root(root: Path) -> Path:
    """The folder holding ``color/`` etc.: ``root`` itself or ``root/frames``."""
    if not (root / "color").is_dir() and (root / "frames" / "color").is_dir():
        return root / "frames"
    return root


def read_scannet_pose(path: Path) -> np.ndarray | None:
    """A ``pose/<n>.txt`` 4x4; None where ScanNet marks the pose invalid (-inf / NaN)."""
    T = read_matrix(path, shapes=((4, 4),))
    return T if np.isfinite(T).all() else None


def _frame_numbers(folder: Path, suffixes: tuple[str, ...]) -> dict[int, Path]:
    out = {}
    for p in folder.iterdir():
        if p.suffix.lower() in suffixes and p.stem.isdigit():
            out[int(p.stem)] = p
    return out


class ScanNetDataset(RGBDDataset):
    """A ScanNet scene folder (see the module docstring)."""

    name = "scannet"

    def __init__(self, root, resolution=None, stride=1, max_frames=None,
                 depth_scale: float = SCANNET_DEPTH_SCALE):
        super().__init__(root, resolution, stride, max_frames)
        if not self.root.is_dir():
            raise DataError("dataset folder not found", self.root)
        base = scannet_root(self.root)
        for sub in ("color", "depth"):
            if not (base / sub).is_dir():
                raise DataError(f"no {sub}/ folder", base)
        self.depth_scale = float(depth_scale)
        colors = _frame_numbers(base / "color", (".jpg", ".jpeg", ".png"))
        if not colors:
            raise DataError("no colour images <n>.jpg", base / "color")
        items = []
        has_poses = (base / "pose").is_dir()
        for n in sorted(colors):
            depth = base / "depth" / f"{n}.png"
            if not depth.is_file():
                raise DataError(f"depth image for {colors[n].name} not found", depth)
            pose = None
            if has_poses:
                pose_file = base / "pose" / f"{n}.txt"
                if not pose_file.is_file():
                    raise DataError(f"pose for {colors[n].name} not found", pose_file)
                pose = read_scannet_pose(pose_file)
            items.append((n, colors[n], depth, pose))
        self._depth_size = self._image_size(items[0][2])
        self.native_intrinsics = self._camera(base, *self._depth_size)
        self._items = items
        self._finalize()

    @staticmethod
    def _image_size(depth_path: Path) -> tuple[int, int]:
        # The depth camera fixes the frame size; one header read at construction.
        d = read_depth(depth_path, SCANNET_DEPTH_SCALE)
        return d.shape[1], d.shape[0]

    @staticmethod
    def _camera(base: Path, width: int, height: int) -> Intrinsics:
        intr_dir = base / "intrinsic"
        for name, native in (("intrinsic_depth.txt", True), ("intrinsic_color.txt", False)):
            p = intr_dir / name
            if p.is_file():
                K = read_matrix(p, shapes=((4, 4), (3, 3)))[:3, :3]
                if not np.isfinite(K).all():
                    raise DataError("non-finite intrinsics", p)
                if native:
                    return Intrinsics.from_matrix(K, width, height)
                # colour K is for the colour image's size, which only an image can tell
                cw, ch = _color_size(base)
                return Intrinsics.from_matrix(K, cw, ch).resize(width, height)
        return preset("scannet").resize(width, height)

    def timestamps(self) -> np.ndarray:
        return np.array([n / SCANNET_FPS for n, *_ in self._items], dtype=np.float64)

    def gt_poses(self) -> np.ndarray:
        nan = np.full((4, 4), np.nan)
        return np.stack([nan if pose is None else pose for *_, pose in self._items])

    def file_checks(self):
        """The images of the selected frames, for :func:`neslam.data.preflight.preflight`
        (colour of any size: it is resized to the depth camera's)."""
        from neslam.data.preflight import FileCheck

        for k, (_, color_path, depth_path, _) in enumerate(self._items):
            yield FileCheck(color_path, "colour", None, index=k)
            yield FileCheck(depth_path, "depth", self._depth_size, index=k)

    def _load(self, item, index: int) -> RGBDFrame:
        n, color_path, depth_path, pose = item
        depth = read_depth(depth_path, self.depth_scale)
        if (depth.shape[1], depth.shape[0]) != self._depth_size:
            raise DataError(f"depth image is {depth.shape[1]}x{depth.shape[0]}, the scene's "
                            f"first one is {self._depth_size[0]}x{self._depth_size[1]}",
                            depth_path)
        color = read_color(color_path)
        if color.shape[:2] != depth.shape:
            color = cv2.resize(color, self._depth_size, interpolation=cv2.INTER_AREA)
        return RGBDFrame(color=color, depth=depth, intrinsics=self.native_intrinsics,
                         pose=None if pose is None else pose.copy(),
                         timestamp=n / SCANNET_FPS, index=index)


def _color_size(base: Path) -> tuple[int, int]:
    first = min(_frame_numbers(base / "color", (".jpg", ".jpeg", ".png")).items())[1]
    c = read_color(first)
    return c.shape[1], c.shape[0]
