"""Pre-flight check of a dataset: every frame's files, before the first frame is processed.

A corrupt image at frame 900 should stop a run before frame 0, not after 899 frames of work.
PNG and JPEG headers are parsed here (a few dozen bytes per file, plus the file's last bytes to
catch truncation), so the check reads no pixel data; other formats are decoded with OpenCV.
All problems are reported at once, each with its file and, where the dataset lists its files,
the listing's line.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from neslam.errors import DataError

__all__ = ["FileCheck", "ImageHeader", "image_header", "check_files", "preflight"]

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_IEND = b"\x00\x00\x00\x00IEND\xaeB`\x82"
# PNG colour type -> channels as OpenCV's IMREAD_UNCHANGED returns them (palette -> BGR)
_PNG_CHANNELS = {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


@dataclass(frozen=True)
class FileCheck:
    """One image a frame needs: ``role`` "colour" or "depth", ``size`` the expected
    ``(width, height)`` or None for any, and where the file is listed (if it is)."""

    path: Path
    role: str
    size: tuple[int, int] | None = None
    listing: Path | None = None
    line: int | None = None
    index: int | None = None  # the frame


@dataclass(frozen=True)
class ImageHeader:
    width: int
    height: int
    dtype: str  # "uint8" or "uint16" (as OpenCV would decode it)
    channels: int


def _png_header(f, path: Path) -> ImageHeader:
    head = f.read(33)
    if len(head) < 33 or head[12:16] != b"IHDR":
        raise DataError("PNG header is truncated or has no IHDR chunk", path)
    width, height, depth, ctype = struct.unpack(">IIBB", head[16:26])
    if ctype not in _PNG_CHANNELS or width == 0 or height == 0:
        raise DataError(f"PNG header is invalid (colour type {ctype}, {width}x{height})", path)
    f.seek(-12, 2)
    if f.read(12) != _PNG_IEND:
        raise DataError("PNG file is truncated (no IEND chunk at its end)", path)
    return ImageHeader(width, height, "uint16" if depth == 16 else "uint8",
                       _PNG_CHANNELS[ctype])


def _jpeg_header(f, path: Path) -> ImageHeader:
    f.seek(2)
    while True:
        b = f.read(1)
        if not b:
            raise DataError("JPEG file ends before its frame header (truncated?)", path)
        if b != b"\xff":
            continue
        marker = f.read(1)
        while marker == b"\xff":  # fill bytes
            marker = f.read(1)
        if not marker:
            raise DataError("JPEG file ends before its frame header (truncated?)", path)
        m = marker[0]
        if m in (0x01, 0xD8) or 0xD0 <= m <= 0xD7:  # markers without a length
            continue
        seg = f.read(2)
        if len(seg) < 2:
            raise DataError("JPEG segment is truncated", path)
        length = struct.unpack(">H", seg)[0]
        if m in _JPEG_SOF:
            body = f.read(6)
            if len(body) < 6:
                raise DataError("JPEG frame header is truncated", path)
            _, height, width, comps = struct.unpack(">BHHB", body)
            break
        f.seek(length - 2, 1)
    f.seek(max(f.seek(0, 2) - 64, 0))
    if b"\xff\xd9" not in f.read():
        raise DataError("JPEG file is truncated (no end-of-image marker)", path)
    return ImageHeader(width, height, "uint8", 1 if comps == 1 else 3)


def image_header(path: str | Path) -> ImageHeader:
    """Size, dtype and channels of an image file, from its header where it is a PNG or
    JPEG (decoded with OpenCV otherwise); :class:`DataError` naming the file if it is
    missing, empty, truncated or not an image."""
    path = Path(path)
    if not path.is_file():
        raise DataError("image file not found", path)
    with open(path, "rb") as f:
        magic = f.read(8)
        if not magic:
            raise DataError("image file is empty", path)
        f.seek(0)
        if magic == _PNG_SIGNATURE:
            return _png_header(f, path)
        if magic[:2] == b"\xff\xd8":
            return _jpeg_header(f, path)
    import cv2

    img = cv2.imdecode(np.fromfile(str(path), dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataError("cannot decode image (corrupt or not an image?)", path)
    return ImageHeader(img.shape[1], img.shape[0], str(img.dtype),
                       1 if img.ndim == 2 else img.shape[2])


def _problem(c: FileCheck) -> str | None:
    where = f"{c.listing}:{c.line}: " if c.listing is not None and c.line is not None else ""
    frame = f" (frame {c.index})" if c.index is not None else ""
    try:
        h = image_header(c.path)
    except DataError as e:
        return f"{where}{e}{frame}"
    msg = None
    if c.role == "depth":
        if h.channels != 1:
            msg = f"depth image must be single-channel, got {h.channels} channels"
        elif h.dtype != "uint16":
            msg = f"depth image must be 16-bit (uint16), got {h.dtype}"
    elif h.dtype != "uint8":
        msg = f"colour image must be 8-bit, got {h.dtype}"
    elif h.channels == 2:
        msg = "colour image has 2 channels (grey + alpha)"
    if msg is None and c.size is not None and (h.width, h.height) != tuple(c.size):
        msg = (f"{c.role} image is {h.width}x{h.height}, expected {c.size[0]}x{c.size[1]} "
               f"(the camera's size)")
    return None if msg is None else f"{where}{c.path}: {msg}{frame}"


def check_files(checks) -> list[str]:
    """One line per problem among :class:`FileCheck` s (empty if all are fine)."""
    return [p for p in map(_problem, checks) if p is not None]


def preflight(dataset, show: int = 20) -> int:
    """Check every file of the dataset's selected frames (its ``file_checks()``) and raise one
    :class:`DataError` listing every problem (the first ``show`` of them in full); returns the
    number of files checked (0 for a dataset that lists no files)."""
    checks = list(dataset.file_checks()) if hasattr(dataset, "file_checks") else []
    problems = check_files(checks)
    if problems:
        more = f"\n  ... and {len(problems) - show} more" if len(problems) > show else ""
        raise DataError(f"pre-flight check: {len(problems)} of {len(checks)} files are bad:\n  "
                        + "\n  ".join(problems[:show]) + more, getattr(dataset, "root", None))
    return len(checks)
