import numpy as np
import pytest

from neslam.data.frame import RGBDFrame


@pytest.fixture(scope="module", autouse=True)
def _one_torch_thread(one_torch_thread):
    """Every baseline test module runs with one torch thread (see tests/conftest.py)."""


class FrameList:
    """A list of frames that quacks like an RGBDDataset (for doctored sequences)."""

    def __init__(self, frames, root=None, intrinsics=None, gt=None, stamps=None):
        self.frames = frames
        self.root = root
        self.intrinsics = intrinsics if intrinsics is not None else frames[0].intrinsics
        self._gt = gt
        self._stamps = stamps

    def gt_poses(self):
        if self._gt is not None:
            return self._gt
        return np.stack([f.pose if f.pose is not None else np.full((4, 4), np.nan)
                         for f in self.frames])

    def timestamps(self):
        if self._stamps is not None:
            return self._stamps
        return np.array([f.timestamp for f in self.frames])

    def __len__(self):
        return len(self.frames)

    def __getitem__(self, i):
        return self.frames[i]

    def __iter__(self):
        return iter(self.frames)


def blank_frame(frame: RGBDFrame) -> RGBDFrame:
    """The same frame with a black image and no depth: a covered lens."""
    return RGBDFrame(np.zeros_like(frame.color), np.zeros_like(frame.depth), frame.intrinsics,
                     frame.pose, frame.timestamp, frame.index)


def ate_cm(gt: np.ndarray, est: np.ndarray) -> float:
    """SE(3)-aligned position RMSE (cm), straight from the geometry layer's Umeyama."""
    from neslam.geometry import umeyama

    _, R, t = umeyama(est[:, :3, 3], gt[:, :3, 3])
    p = est[:, :3, 3] @ R.T + t
    return float(np.sqrt(np.mean(np.sum((p - gt[:, :3, 3]) ** 2, axis=1))) * 100)


def static_cm(gt: np.ndarray) -> float:
    p = gt[:, :3, 3]
    return float(np.sqrt(np.mean(np.sum((p - p.mean(0)) ** 2, axis=1))) * 100)
