"""Trajectory files in TUM format (``timestamp tx ty tz qx qy qz qw``), as evo reads them."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from neslam.errors import DataError
from neslam.geometry.pose import is_valid_pose, matrix_to_tum, tum_to_matrix
from neslam.io_utils import atomic_write_text, iter_text_rows


def read_tum_trajectory(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory: ``(timestamps (N,), poses (N, 4, 4))`` camera-to-world.

    Raises DataError naming the file and line for a malformed line, a non-finite value or a
    zero quaternion; an empty file is an error too.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError("trajectory file not found", path)
    stamps, rows = [], []
    for lineno, parts, s in iter_text_rows(path):
        if len(parts) != 8:
            raise DataError(f"expected 8 values 'timestamp tx ty tz qx qy qz qw', got "
                            f"{len(parts)}", path, lineno)
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise DataError(f"non-numeric value in '{s}'", path, lineno) from None
        if not all(np.isfinite(vals)):
            raise DataError("non-finite value (NaN/inf)", path, lineno)
        if np.linalg.norm(vals[4:]) < 1e-8:
            raise DataError("zero quaternion", path, lineno)
        stamps.append(vals[0])
        rows.append(vals[1:])
    if not rows:
        raise DataError("trajectory file has no poses", path)
    poses = tum_to_matrix(torch.tensor(rows, dtype=torch.float64)).numpy()
    return np.asarray(stamps, dtype=np.float64), poses


def write_tum_trajectory(path: str | Path, timestamps, poses) -> None:
    """Write ``(N,)`` timestamps and ``(N, 4, 4)`` camera-to-world poses atomically.

    Refuses (before writing anything) poses that are non-finite or not rigid.
    """
    atomic_write_text(path, TUM_HEADER + "".join(tum_lines(timestamps, poses, path)))


TUM_HEADER = "# timestamp tx ty tz qx qy qz qw\n"


def tum_lines(timestamps, poses, path: str | Path = "trajectory") -> list[str]:
    """The TUM text lines (newline-terminated) of ``(N,)`` timestamps and ``(N, 4, 4)``
    camera-to-world poses; refuses non-finite or non-rigid poses, naming ``path``."""
    timestamps = np.asarray(timestamps, dtype=np.float64).reshape(-1)
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) != len(timestamps):
        raise DataError(f"need (N,) timestamps and (N, 4, 4) poses, got {timestamps.shape} "
                        f"and {poses.shape}", path)
    valid = is_valid_pose(torch.from_numpy(poses)).numpy()
    if not valid.all():
        bad = int(np.flatnonzero(~valid)[0])
        raise DataError(f"pose {bad} (t={timestamps[bad]:.6f}) is not a finite rigid transform",
                        path)
    tum = matrix_to_tum(torch.from_numpy(poses)).numpy()
    return [f"{t:.6f} " + " ".join(f"{v:.9f}" for v in row) + "\n"
            for t, row in zip(timestamps, tum)]
