"""Image and small text-file I/O shared by every loader.

Readers raise :class:`~neslam.errors.DataError` naming the file (and line) for anything
missing, unreadable or of the wrong kind; writers are atomic (temp file + ``os.replace``),
so a failed write never leaves a half-written image behind.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from neslam.errors import DataError
from neslam.geometry.camera import Intrinsics
from neslam.io_utils import atomic_write_bytes

__all__ = [
    "read_color",
    "read_depth",
    "write_color",
    "write_depth",
    "read_matrix",
    "read_matrix_rows",
    "check_same_size",
    "read_intrinsics_json",
]


def _imread(path: str | Path, flags: int) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise DataError("image file not found", path)
    # imdecode on the bytes, because imread prints a warning and returns None for both
    # "missing" and "corrupt" and we want to tell the user which one it is.
    buf = np.fromfile(str(path), dtype=np.uint8)
    if buf.size == 0:
        raise DataError("image file is empty", path)
    img = cv2.imdecode(buf, flags)
    if img is None:
        raise DataError("cannot decode image (corrupt or truncated file?)", path)
    return img


def read_color(path: str | Path) -> np.ndarray:
    """Read an 8-bit colour image as ``(H, W, 3)`` float32 RGB in [0, 1].

    Grey images are expanded to three channels and an alpha channel is dropped.
    """
    img = _imread(path, cv2.IMREAD_UNCHANGED)
    if img.dtype != np.uint8:
        raise DataError(f"colour image must be 8-bit, got {img.dtype}", path)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    elif img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    else:
        raise DataError(f"colour image has {img.shape[2]} channels", path)
    return img.astype(np.float32) / 255.0


def read_depth(path: str | Path, scale: float) -> np.ndarray:
    """Read a 16-bit single-channel depth PNG as ``(H, W)`` float32 metres (value / scale).

    A value of 0 means "no reading" and stays 0. Anything but uint16 with one channel is
    refused: an 8-bit or colour "depth" image is a broken export, not something to guess at.
    """
    if not scale > 0:
        raise DataError(f"depth scale must be > 0, got {scale}", path)
    img = _imread(path, cv2.IMREAD_UNCHANGED)
    if img.ndim != 2:
        raise DataError(f"depth image must be single-channel, got {img.shape[2]} channels", path)
    if img.dtype != np.uint16:
        raise DataError(f"depth image must be 16-bit (uint16), got {img.dtype}", path)
    return img.astype(np.float32) / np.float32(scale)


def _atomic_imwrite(path: str | Path, img: np.ndarray) -> None:
    path = Path(path)
    ext = path.suffix.lower() or ".png"
    ok, buf = cv2.imencode(ext, img)
    if not ok:
        raise DataError(f"cannot encode image as '{ext}'", path)
    atomic_write_bytes(path, buf.tobytes())  # mode 0644, like every result file


def write_color(path: str | Path, img: np.ndarray) -> None:
    """Write ``(H, W, 3)`` RGB, float in [0, 1] (clipped) or uint8, atomically."""
    img = np.asarray(img)
    if img.ndim != 3 or img.shape[2] != 3:
        raise DataError(f"colour image must be (H, W, 3), got {img.shape}", path)
    if img.dtype != np.uint8:
        if not np.isfinite(img).all():
            raise DataError("colour image has non-finite values", path)
        img = np.round(np.clip(img, 0.0, 1.0) * 255.0).astype(np.uint8)
    _atomic_imwrite(path, cv2.cvtColor(img, cv2.COLOR_RGB2BGR))


def write_depth(path: str | Path, depth_m: np.ndarray, scale: float) -> None:
    """Write ``(H, W)`` metres as a 16-bit PNG of ``round(depth * scale)``, atomically.

    Values are clipped to the 16-bit range; NaN, inf and negative depths become 0 (missing).
    """
    depth = np.asarray(depth_m, dtype=np.float64)
    if depth.ndim != 2:
        raise DataError(f"depth image must be (H, W), got {depth.shape}", path)
    if not scale > 0:
        raise DataError(f"depth scale must be > 0, got {scale}", path)
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0)
    raw = np.clip(np.round(depth * scale), 0, np.iinfo(np.uint16).max).astype(np.uint16)
    if Path(path).suffix.lower() not in (".png", ""):
        raise DataError("16-bit depth must be written as .png", path)
    _atomic_imwrite(path, raw)


def check_same_size(depth: np.ndarray, depth_path, color: np.ndarray, color_path) -> None:
    """DataError naming the depth file when it is not the size of its colour image."""
    if depth.shape[:2] != color.shape[:2]:
        raise DataError(
            f"depth image is {depth.shape[1]}x{depth.shape[0]} but its colour image "
            f"{color_path} is {color.shape[1]}x{color.shape[0]}",
            depth_path,
        )


def read_matrix_rows(path: str | Path) -> list[tuple[int, list[float]]]:
    """Numeric rows of a whitespace text file as ``[(line number, values), ...]``.

    Blank lines and ``#`` comments are skipped; a non-numeric token is a DataError with
    file:line. ``nan``/``inf`` parse (callers decide what a non-finite value means).
    """
    path = Path(path)
    if not path.is_file():
        raise DataError("file not found", path)
    rows = []
    with open(path, encoding="utf-8", errors="replace") as f:
        for lineno, line in enumerate(f, 1):
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            try:
                rows.append((lineno, [float(v) for v in s.replace(",", " ").split()]))
            except ValueError:
                raise DataError(f"non-numeric value in '{s}'", path, lineno) from None
    return rows


def read_matrix(path: str | Path, shapes=((4, 4),)) -> np.ndarray:
    """A small matrix stored as text rows (ScanNet pose / intrinsic files).

    ``shapes`` lists the accepted ``(rows, cols)``; a row of the wrong length or a
    different row count is a DataError with file:line.
    """
    rows = read_matrix_rows(path)
    if not rows:
        raise DataError("file has no numbers", path)
    ncols = len(rows[0][1])
    for lineno, vals in rows:
        if len(vals) != ncols:
            raise DataError(f"expected {ncols} values, got {len(vals)}", path, lineno)
    shape = (len(rows), ncols)
    if shape not in [tuple(s) for s in shapes]:
        want = " or ".join(f"{r}x{c}" for r, c in shapes)
        raise DataError(f"expected a {want} matrix, got {shape[0]}x{shape[1]}", path)
    return np.array([vals for _, vals in rows], dtype=np.float64)


def read_intrinsics_json(path: str | Path) -> tuple[Intrinsics, dict]:
    """``intrinsics.json`` with keys fx, fy, cx, cy, width, height and optional ``dist``
    (OpenCV order k1 k2 p1 p2 [k3 ...]); returns the intrinsics and the whole dict, so
    callers can pick optional extras such as ``depth_scale``.
    """
    path = Path(path)
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except FileNotFoundError:
        raise DataError("intrinsics file not found", path) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise DataError(f"not valid JSON ({e})", path) from None
    if not isinstance(data, dict):
        raise DataError("expected a JSON object with fx, fy, cx, cy, width, height", path)
    missing = [k for k in ("fx", "fy", "cx", "cy", "width", "height") if k not in data]
    if missing:
        raise DataError(f"missing field(s) {missing}", path)
    try:
        dist = tuple(float(d) for d in data.get("dist") or ())
        intr = Intrinsics(float(data["fx"]), float(data["fy"]), float(data["cx"]),
                          float(data["cy"]), int(data["width"]), int(data["height"]), dist)
    except (TypeError, ValueError) as e:
        raise DataError(f"bad intrinsics value: {e}", path) from None
    return intr, data
