"""Writing a synthetic scene as a TUM-layout folder, atomically.

Everything goes into a hidden temporary folder next to the target, which is renamed into
place only once complete, so a failure never leaves a half-written scene behind.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np

from neslam.errors import DataError
from neslam.geometry import Intrinsics

DEPTH_SCALE = 5000.0  # TUM: 16-bit PNG value / 5000 = metres


def check_target(out_dir: Path, overwrite: bool) -> None:
    """Refuse (before any work) a target that is a file, or a non-empty folder."""
    if out_dir.exists() and not out_dir.is_dir():
        raise DataError("output path exists and is not a folder", out_dir)
    if out_dir.is_dir() and any(out_dir.iterdir()) and not overwrite:
        raise DataError("output folder exists and is not empty (pass overwrite=True / "
                        "--overwrite to replace it)", out_dir)


@contextlib.contextmanager
def atomic_folder(out_dir: Path, overwrite: bool):
    """Yield a temporary folder that replaces ``out_dir`` when the block succeeds."""
    out_dir = Path(out_dir)
    check_target(out_dir, overwrite)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out_dir.parent, prefix=f".{out_dir.name}.tmp-"))
    try:
        yield tmp
        old = None
        if out_dir.exists():
            old = out_dir.parent / f".{out_dir.name}.old-{os.getpid()}"
            os.replace(out_dir, old)
        os.replace(tmp, out_dir)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_color_png(path: Path, color: np.ndarray) -> None:
    """``(H, W, 3)`` float RGB in [0, 1] -> 8-bit PNG."""
    img = np.clip(np.round(color * 255.0), 0, 255).astype(np.uint8)
    if not cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
        raise DataError("cannot write image", path)


def write_depth_png(path: Path, depth: np.ndarray, scale: float = DEPTH_SCALE) -> None:
    """``(H, W)`` metres -> 16-bit PNG of ``round(depth * scale)`` (0 = missing)."""
    d = np.clip(np.round(np.asarray(depth, np.float64) * scale), 0, 65535).astype(np.uint16)
    if not cv2.imwrite(str(path), d):
        raise DataError("cannot write depth image", path)


def write_list(path: Path, header: str, stamps, files) -> None:
    """A TUM ``timestamp filename`` list."""
    with open(path, "w") as f:
        f.write(f"# {header}\n# timestamp filename\n")
        for t, name in zip(stamps, files):
            f.write(f"{t:.6f} {name}\n")


def write_intrinsics(path: Path, intr: Intrinsics) -> None:
    data = {"fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy, "width": intr.width,
            "height": intr.height, "dist": list(intr.dist), "depth_scale": DEPTH_SCALE}
    path.write_text(json.dumps(data, indent=2) + "\n")


def write_json(path: Path, data: dict) -> None:
    path.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
