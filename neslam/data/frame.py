"""The one frame type and the one dataset interface every loader implements."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from neslam.errors import ShapeError
from neslam.geometry.camera import Intrinsics


@dataclass
class RGBDFrame:
    """One RGB-D frame.

    Attributes:
        color: ``(H, W, 3)`` float32 RGB in [0, 1].
        depth: ``(H, W)`` float32 metres, 0 = missing.
        intrinsics: camera of this frame (at this resolution, undistorted).
        pose: ``(4, 4)`` float64 camera-to-world (OpenCV camera frame) or None if unknown
            or invalid in the source data.
        timestamp: seconds (for synthetic/ScanNet/Replica frames: index / fps).
        index: position in the dataset after stride/max-frames.
        depth_clean: ``(H, W)`` noise-free depth where the dataset has it (synthetic scenes).
        image_mask: ``(H, W)`` bool, False where the pixel holds no image (outside the
            undistorted image); None = every pixel holds image.
    """

    color: np.ndarray
    depth: np.ndarray
    intrinsics: Intrinsics
    pose: np.ndarray | None = None
    timestamp: float = 0.0
    index: int = 0
    depth_clean: np.ndarray | None = None
    image_mask: np.ndarray | None = None

    def __post_init__(self) -> None:
        H, W = self.intrinsics.height, self.intrinsics.width
        if self.color.shape != (H, W, 3):
            raise ShapeError(f"frame {self.index}: color {self.color.shape} != {(H, W, 3)}")
        if self.depth.shape != (H, W):
            raise ShapeError(f"frame {self.index}: depth {self.depth.shape} != {(H, W)}")
        if self.image_mask is not None and self.image_mask.shape != (H, W):
            raise ShapeError(f"frame {self.index}: image_mask {self.image_mask.shape} != "
                             f"{(H, W)}")
        if self.pose is not None and self.pose.shape != (4, 4):
            raise ShapeError(f"frame {self.index}: pose {self.pose.shape} != (4, 4)")

    @property
    def height(self) -> int:
        return self.intrinsics.height

    @property
    def width(self) -> int:
        return self.intrinsics.width

    def color_tensor(self, device=None) -> torch.Tensor:
        """``(1, 3, H, W)`` float32."""
        return torch.from_numpy(np.ascontiguousarray(self.color)).permute(2, 0, 1)[None].to(device)

    def depth_tensor(self, device=None) -> torch.Tensor:
        """``(1, 1, H, W)`` float32."""
        return torch.from_numpy(np.ascontiguousarray(self.depth))[None, None].to(device)

    def pose_tensor(self, device=None, dtype=torch.float32) -> torch.Tensor | None:
        """``(4, 4)`` or None."""
        if self.pose is None:
            return None
        return torch.from_numpy(self.pose).to(device=device, dtype=dtype)


class RGBDDataset:
    """Base of every loader: ``len``, indexing, iteration; resolution, stride, max frames.

    Subclasses fill ``self._items`` (one opaque record per source frame, in time order) and
    implement :meth:`_load(item, index)` returning an :class:`RGBDFrame` at native resolution
    with undistortion applied. Resizing is done here, once, for every loader.
    """

    name = "rgbd"

    def __init__(
        self,
        root: str | Path,
        resolution: tuple[int, int] | None = None,
        stride: int = 1,
        max_frames: int | None = None,
    ):
        self.root = Path(root)
        if stride < 1:
            raise ShapeError(f"stride must be >= 1, got {stride}")
        if max_frames is not None and max_frames < 1:
            raise ShapeError(f"max_frames must be >= 1, got {max_frames}")
        if resolution is not None and (resolution[0] <= 0 or resolution[1] <= 0):
            raise ShapeError(f"resolution must be positive (width, height), got {resolution}")
        self.resolution = resolution
        self.stride = stride
        self.max_frames = max_frames
        self._items: list = []

    # subclasses set self.native_intrinsics and self._items, then call _finalize()
    def _finalize(self) -> None:
        items = self._items[:: self.stride]
        if self.max_frames is not None:
            items = items[: self.max_frames]
        self._items = items

    @property
    def intrinsics(self) -> Intrinsics:
        """Intrinsics of the frames this dataset returns (after resize, undistorted)."""
        intr = self.native_intrinsics.without_distortion()
        if self.resolution is not None:
            intr = intr.resize(*self.resolution)
        return intr

    def __len__(self) -> int:
        return len(self._items)

    def __getitem__(self, i: int) -> RGBDFrame:
        if i < 0:
            i += len(self)
        if not 0 <= i < len(self):
            raise IndexError(f"frame index {i} out of range for {len(self)} frames")
        frame = self._load(self._items[i], i)
        if self.resolution is not None and (frame.width, frame.height) != tuple(self.resolution):
            frame = resize_frame(frame, *self.resolution)
        return frame

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]

    def _load(self, item, index: int) -> RGBDFrame:  # pragma: no cover - abstract
        raise NotImplementedError

    def file_checks(self):
        """:class:`~neslam.data.preflight.FileCheck` s of the selected frames' images, for
        the pre-flight check (none here: a dataset without files is not checked)."""
        return ()

    def timestamps(self) -> np.ndarray:
        """Timestamps ``(N,)`` of the frames, without loading images."""
        raise NotImplementedError

    def gt_poses(self) -> np.ndarray:
        """Ground-truth camera-to-world ``(N, 4, 4)``; NaN where unknown/invalid."""
        raise NotImplementedError


def resize_frame(frame: RGBDFrame, width: int, height: int) -> RGBDFrame:
    """Resize colour (area) and depth (nearest, so no invented depths at edges)."""
    import cv2

    color = cv2.resize(frame.color, (width, height), interpolation=cv2.INTER_AREA)
    depth = cv2.resize(frame.depth, (width, height), interpolation=cv2.INTER_NEAREST)
    clean = None
    if frame.depth_clean is not None:
        clean = cv2.resize(frame.depth_clean, (width, height), interpolation=cv2.INTER_NEAREST)
    mask = None
    if frame.image_mask is not None:
        # a pixel holds image only where all of its source pixels did (area resize < 1)
        area = cv2.resize(frame.image_mask.astype(np.float32), (width, height),
                          interpolation=cv2.INTER_AREA)
        mask = area > 1.0 - 1e-6
    return RGBDFrame(
        color=color.astype(np.float32),
        depth=depth.astype(np.float32),
        intrinsics=frame.intrinsics.resize(width, height),
        pose=frame.pose,
        timestamp=frame.timestamp,
        index=frame.index,
        depth_clean=clean,
        image_mask=mask,
    )
