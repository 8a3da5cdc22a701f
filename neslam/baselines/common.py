"""Bookkeeping every tracking baseline shares: results, lost frames, output, ORB matching.

The trackers themselves are pure (frames in, poses out); this module turns their per-frame
answers into a :class:`TrackResult` and writes it atomically.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from neslam.data.frame import RGBDDataset
from neslam.data.trajectory import write_tum_trajectory
from neslam.errors import DataError
from neslam.io_utils import write_json_atomic
from neslam.logs import progress_bar


@dataclass
class TrackResult:
    """Output of one tracking run.

    Attributes:
        name: method name.
        timestamps: ``(N,)`` seconds of the frames with a pose.
        poses: ``(N, 4, 4)`` camera-to-world estimates.
        lost: ``(N,)`` True where the pose came from the motion model, not from tracking.
        frame_times: ``(N,)`` seconds spent on each frame.
        indices: ``(N,)`` dataset indices of the rows (all frames for odometry, registered
            frames only for COLMAP).
        extra: method-specific figures (keyframes, registration rate, ...).
    """

    name: str
    timestamps: np.ndarray
    poses: np.ndarray
    lost: np.ndarray
    frame_times: np.ndarray
    indices: np.ndarray
    extra: dict = field(default_factory=dict)

    @property
    def frames_lost(self) -> int:
        return int(np.count_nonzero(self.lost))

    def summary(self) -> dict:
        n = len(self.frame_times)
        return {
            "name": self.name,
            "frames": int(len(self.poses)),
            "frames_lost": self.frames_lost,
            "seconds_per_frame": float(np.mean(self.frame_times)) if n else 0.0,
            "seconds_per_frame_std": float(np.std(self.frame_times)) if n else 0.0,
            "seconds_total": float(np.sum(self.frame_times)),
            **self.extra,
        }


def run_tracker(tracker, dataset: RGBDDataset, name: str, progress: bool = True) -> TrackResult:
    """Feed every frame of ``dataset`` to ``tracker.track(frame) -> (T_wc, ok)``."""
    if len(dataset) == 0:
        raise DataError("dataset has no frames", getattr(dataset, "root", None))
    poses, lost, times, stamps = [], [], [], []
    for frame in progress_bar(dataset, desc=name, disable=not progress, leave=False):
        t0 = time.perf_counter()
        T, ok = tracker.track(frame)
        times.append(time.perf_counter() - t0)
        poses.append(T)
        lost.append(not ok)
        stamps.append(frame.timestamp)
    extra = tracker.stats() if hasattr(tracker, "stats") else {}
    return TrackResult(
        name=name,
        timestamps=np.asarray(stamps, dtype=np.float64),
        poses=np.stack(poses).astype(np.float64),
        lost=np.asarray(lost, dtype=bool),
        frame_times=np.asarray(times),
        indices=np.arange(len(poses)),
        extra=extra,
    )




def save_result(result: TrackResult, out_dir: str | Path) -> Path:
    """Write ``trajectory.txt`` (TUM) and ``stats.json`` into ``out_dir``; returns the former."""
    out_dir = Path(out_dir)
    traj = out_dir / "trajectory.txt"
    if len(result.poses):
        write_tum_trajectory(traj, result.timestamps, result.poses)
    stats = result.summary()
    stats["lost_indices"] = np.flatnonzero(result.lost).tolist()
    write_json_atomic(out_dir / "stats.json", stats)
    return traj


def ratio_matches(desc_q: np.ndarray, desc_t: np.ndarray, ratio: float) -> np.ndarray:
    """``(P, 2)`` index pairs (query, train) of binary descriptors ``(N, 32)`` uint8 passing
    Lowe's ratio test (the ORB tracker and its window refinement share it)."""
    if len(desc_q) < 2 or len(desc_t) < 2:
        return np.zeros((0, 2), dtype=int)
    import cv2

    matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
    pairs = []
    for m in matcher.knnMatch(desc_q, desc_t, k=2):
        if len(m) == 2 and m[0].distance < ratio * m[1].distance:
            pairs.append((m[0].queryIdx, m[0].trainIdx))
    return np.asarray(pairs, dtype=int).reshape(-1, 2)
