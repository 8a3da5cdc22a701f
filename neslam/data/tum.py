"""TUM RGB-D benchmark sequences (and synthetic scenes written in the same layout).

Layout: ``rgb.txt`` / ``depth.txt`` (``timestamp path`` lines), ``rgb/*.png`` 8-bit colour,
``depth/*.png`` 16-bit depth (metres = value / 5000), optional ``groundtruth.txt``
(``timestamp tx ty tz qx qy qz qw``, camera-to-world, OpenCV camera frame), optional
``intrinsics.json`` and, for synthetic scenes, ``depth_clean.txt`` + ``depth_clean/``.

Rules (each documented where it is implemented):

* colour and depth are paired by :func:`associate`, the benchmark's ``associate.py`` rule;
* the ground-truth pose of a frame is interpolated at its **colour** timestamp by
  :func:`interpolate_poses`; a frame without a mocap sample within ``gt_max_gap`` seconds
  on *both* sides has no pose (None / NaN);
* colour is undistorted bilinearly and depth with nearest neighbour, with the same maps:
  the TUM README states the depth images are registered to the colour camera.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from neslam.data.frame import RGBDDataset, RGBDFrame
from neslam.data.io import check_same_size, read_color, read_depth, read_intrinsics_json
from neslam.data.trajectory import read_tum_trajectory
from neslam.errors import DataError
from neslam.geometry.camera import Intrinsics, preset, undistort_maps
from neslam.geometry.pose import make_pose, so3_exp, so3_log
from neslam.io_utils import iter_text_rows

TUM_DEPTH_SCALE = 5000.0


def read_file_list(path: str | Path) -> tuple[np.ndarray, list[str], list[int]]:
    """Parse a TUM ``timestamp path`` list: ``(stamps (N,), paths, line numbers)``.

    Stricter than ``associate.py``, which silently drops odd lines: a line without a
    numeric timestamp and a path, or a repeated timestamp, is a DataError with file:line.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError("file list not found", path)
    stamps, names, lines, seen = [], [], [], {}
    for lineno, parts, s in iter_text_rows(path):
        if len(parts) < 2:
            raise DataError(f"expected 'timestamp path', got '{s}'", path, lineno)
        try:
            t = float(parts[0])
        except ValueError:
            raise DataError(f"non-numeric timestamp '{parts[0]}'", path, lineno) from None
        if not np.isfinite(t):
            raise DataError(f"non-finite timestamp '{parts[0]}'", path, lineno)
        if t in seen:
            raise DataError(f"timestamp {parts[0]} repeats line {seen[t]}", path, lineno)
        seen[t] = lineno
        stamps.append(t)
        names.append(parts[1])
        lines.append(lineno)
    return np.asarray(stamps, dtype=np.float64), names, lines


def associate(
    first: np.ndarray, second: np.ndarray, max_difference: float = 0.02, offset: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Pair two timestamp lists as the benchmark's ``associate.py`` does.

    Every pair with ``|a - (b + offset)| < max_difference`` is a candidate; candidates are
    taken greedily by increasing difference (ties by a, then b, as Python sorts the tuples)
    and each stamp is used at most once.

    Args:
        first: ``(N,)`` timestamps. second: ``(M,)`` timestamps.

    Returns:
        ``(idx_first (K,), idx_second (K,))`` int64, sorted by the first timestamp.
    """
    a = np.asarray(first, dtype=np.float64).reshape(-1)
    b = np.asarray(second, dtype=np.float64).reshape(-1) + offset
    if len(a) == 0 or len(b) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    # Only stamps of `second` within the window can match, so search a sorted copy instead
    # of forming all N x M differences.
    order = np.argsort(b, kind="stable")
    bs = b[order]
    lo = np.searchsorted(bs, a - max_difference, side="left")
    hi = np.searchsorted(bs, a + max_difference, side="right")
    counts = hi - lo
    ia = np.repeat(np.arange(len(a)), counts)
    # k-th candidate overall = lo[i] + (k - first candidate index of its group i)
    ib = order[np.repeat(lo - np.cumsum(counts) + counts, counts) + np.arange(counts.sum())]
    diff = np.abs(a[ia] - b[ib])
    keep = diff < max_difference
    ia, ib, diff = ia[keep], ib[keep], diff[keep]
    # associate.py sorts (diff, a, b) tuples; the stamps order like their values.
    cand = np.lexsort((b[ib], a[ia], diff))
    used_a = np.zeros(len(a), bool)
    used_b = np.zeros(len(b), bool)
    out_a, out_b = [], []
    for k in cand:
        i, j = ia[k], ib[k]
        if not used_a[i] and not used_b[j]:
            used_a[i] = used_b[j] = True
            out_a.append(i)
            out_b.append(j)
    out_a, out_b = np.asarray(out_a, np.int64), np.asarray(out_b, np.int64)
    s = np.argsort(a[out_a], kind="stable")
    return out_a[s], out_b[s]


def interpolate_poses(
    stamps: np.ndarray, poses: np.ndarray, query: np.ndarray, max_gap: float = 0.02
) -> np.ndarray:
    """Ground-truth poses at ``query`` times: linear translation, slerp rotation.

    The two bracketing samples ``t0 <= t <= t1`` are used; the result is NaN where either is
    missing or farther than ``max_gap`` seconds from ``t`` (a mocap dropout or a frame
    outside the recorded span), so no pose is ever extrapolated.

    Args:
        stamps: ``(M,)`` sample times. poses: ``(M, 4, 4)`` camera-to-world.
        query: ``(N,)`` times.

    Returns:
        ``(N, 4, 4)`` float64, NaN rows where there is no ground truth.
    """
    stamps = np.asarray(stamps, dtype=np.float64)
    order = np.argsort(stamps, kind="stable")
    stamps, poses = stamps[order], np.asarray(poses, dtype=np.float64)[order]
    q = np.asarray(query, dtype=np.float64).reshape(-1)
    out = np.full((len(q), 4, 4), np.nan)
    if len(stamps) == 0 or len(q) == 0:
        return out
    i0 = np.searchsorted(stamps, q, side="right") - 1
    i1 = np.searchsorted(stamps, q, side="left")
    ok = (i0 >= 0) & (i1 < len(stamps))
    i0c, i1c = np.clip(i0, 0, len(stamps) - 1), np.clip(i1, 0, len(stamps) - 1)
    ok &= (q - stamps[i0c] <= max_gap) & (stamps[i1c] - q <= max_gap)
    if not ok.any():
        return out
    i0, i1, q = i0c[ok], i1c[ok], q[ok]
    span = stamps[i1] - stamps[i0]
    alpha = np.where(span > 0, (q - stamps[i0]) / np.where(span > 0, span, 1.0), 0.0)
    P0 = torch.from_numpy(poses[i0])
    P1 = torch.from_numpy(poses[i1])
    al = torch.from_numpy(alpha)
    R0, R1 = P0[:, :3, :3], P1[:, :3, :3]
    # slerp: R0 exp(alpha log(R0^T R1)), the geodesic between the two rotations
    w = so3_log(R0.transpose(-1, -2) @ R1)
    R = R0 @ so3_exp(al[:, None] * w)
    t = (1 - al[:, None]) * P0[:, :3, 3] + al[:, None] * P1[:, :3, 3]
    out[ok] = make_pose(R, t).numpy()
    return out


def tum_preset_for(root: Path) -> str:
    """``tum_fr1``/``fr2``/``fr3`` from a folder name such as ``..._freiburg2_...``."""
    m = re.search(r"(?:freiburg|fr)_?([123])", root.name.lower())
    return f"tum_fr{m.group(1)}" if m else "tum_fr1"


@dataclass(frozen=True)
class _Item:
    stamp: float
    rgb: Path
    depth: Path
    clean: Path | None
    pose: np.ndarray | None
    lines: tuple = ()  # (rgb.txt line, depth.txt line, depth_clean.txt line or None)


class TUMDataset(RGBDDataset):
    """A TUM RGB-D sequence folder (see the module docstring for the layout and rules).

    Args:
        root: the sequence folder.
        resolution: ``(width, height)`` to resize to, or None for native.
        stride, max_frames: subsampling, applied after association.
        max_dt: colour/depth association window in seconds (``associate.py`` default).
        gt_max_gap: the ground-truth interpolation rule of :func:`interpolate_poses`.
        depth_scale: raw units per metre; default ``intrinsics.json``'s ``depth_scale`` or
            5000.
    """

    name = "tum"

    def __init__(self, root, resolution=None, stride=1, max_frames=None, max_dt=0.02,
                 gt_max_gap=0.02, depth_scale: float | None = None):
        super().__init__(root, resolution, stride, max_frames)
        root = self.root
        if not root.is_dir():
            raise DataError("dataset folder not found", root)
        intr_file = root / "intrinsics.json"
        extras: dict = {}
        if intr_file.is_file():
            self.native_intrinsics, extras = read_intrinsics_json(intr_file)
            self.camera = "intrinsics.json"
        else:
            self.camera = tum_preset_for(root)
            self.native_intrinsics = preset(self.camera)
        if depth_scale is None:
            depth_scale = extras.get("depth_scale", TUM_DEPTH_SCALE)
        try:
            self.depth_scale = float(depth_scale)
        except (TypeError, ValueError):
            raise DataError(f"depth_scale must be a number, got {depth_scale!r}",
                            intr_file) from None
        if not self.depth_scale > 0:
            raise DataError(f"depth_scale must be > 0, got {self.depth_scale}", intr_file)

        t_rgb, rgb, rgb_lines = read_file_list(root / "rgb.txt")
        t_dep, dep, dep_lines = read_file_list(root / "depth.txt")
        ia, ib = associate(t_rgb, t_dep, max_dt)
        clean = None
        if (root / "depth_clean.txt").is_file() and (root / "depth_clean").is_dir():
            t_cl, cl, cl_lines = read_file_list(root / "depth_clean.txt")
            ic, jc = associate(t_rgb, t_cl, max_dt)
            clean = dict(zip(ic.tolist(), jc.tolist()))
        if len(ia) == 0:
            raise DataError(
                f"no colour/depth pairs within {max_dt} s ({len(t_rgb)} colour, "
                f"{len(t_dep)} depth entries)", root)

        gt_file = root / "groundtruth.txt"
        self.gt_stamps = np.zeros(0)
        poses = np.full((len(ia), 4, 4), np.nan)
        if gt_file.is_file():
            self.gt_stamps, gt = read_tum_trajectory(gt_file)
            poses = interpolate_poses(self.gt_stamps, gt, t_rgb[ia], gt_max_gap)

        items = []
        for k, (i, j) in enumerate(zip(ia.tolist(), ib.tolist())):
            rgb_path = _existing(root, rgb[i], root / "rgb.txt", rgb_lines[i])
            dep_path = _existing(root, dep[j], root / "depth.txt", dep_lines[j])
            cl_path = cl_line = None
            if clean is not None and i in clean:
                c = clean[i]
                cl_path = _existing(root, cl[c], root / "depth_clean.txt", cl_lines[c])
                cl_line = cl_lines[c]
            pose = poses[k] if np.isfinite(poses[k]).all() else None
            items.append(_Item(float(t_rgb[i]), rgb_path, dep_path, cl_path, pose,
                               (rgb_lines[i], dep_lines[j], cl_line)))
        self._stats = dict(n_rgb=len(t_rgb), n_depth=len(t_dep), n_associated=len(items),
                           rgb_span=(float(t_rgb.min()), float(t_rgb.max())))
        self._items = items
        self._finalize()
        self._maps = None
        self._mask = None

    # --- metadata without loading images ----------------------------------------------
    def timestamps(self) -> np.ndarray:
        return np.array([it.stamp for it in self._items], dtype=np.float64)

    def gt_poses(self) -> np.ndarray:
        nan = np.full((4, 4), np.nan)
        return np.stack([nan if it.pose is None else it.pose for it in self._items])

    def summary(self) -> dict:
        """Association and ground-truth coverage of the selected frames."""
        stamps = self.timestamps()
        has_gt = np.array([it.pose is not None for it in self._items])
        gt = self.gt_stamps
        return dict(
            **self._stats,
            n_frames=len(self),
            n_with_gt=int(has_gt.sum()),
            gt_coverage=float(has_gt.mean()),
            frame_span=(float(stamps[0]), float(stamps[-1])),
            gt_span=(float(gt.min()), float(gt.max())) if len(gt) else None,
            camera=self.camera,
        )

    def file_checks(self):
        """The images of the selected frames, for :func:`neslam.data.preflight.preflight`."""
        from neslam.data.preflight import FileCheck

        size = (self.native_intrinsics.width, self.native_intrinsics.height)
        root = self.root
        for k, it in enumerate(self._items):
            yield FileCheck(it.rgb, "colour", size, root / "rgb.txt", it.lines[0], k)
            yield FileCheck(it.depth, "depth", size, root / "depth.txt", it.lines[1], k)
            if it.clean is not None:
                yield FileCheck(it.clean, "depth", size, root / "depth_clean.txt", it.lines[2],
                                k)

    # --- frames -------------------------------------------------------------------------
    def _undistort(self, img: np.ndarray, interpolation: int) -> np.ndarray:
        if not self.native_intrinsics.has_distortion:
            return img
        if self._maps is None:
            self._maps = undistort_maps(self.native_intrinsics)
        return cv2.remap(img, *self._maps, interpolation, borderMode=cv2.BORDER_CONSTANT)

    def _image_mask(self) -> np.ndarray | None:
        """``(H, W)`` bool: the undistorted pixels whose source lies inside the image."""
        if not self.native_intrinsics.has_distortion:
            return None
        if self._mask is None:
            intr = self.native_intrinsics
            ones = np.ones((intr.height, intr.width), np.float32)
            self._mask = self._undistort(ones, cv2.INTER_LINEAR) > 1.0 - 1e-6
        return self._mask

    def _load(self, item: _Item, index: int) -> RGBDFrame:
        intr: Intrinsics = self.native_intrinsics
        color = read_color(item.rgb)
        if color.shape[:2] != (intr.height, intr.width):
            raise DataError(
                f"colour image is {color.shape[1]}x{color.shape[0]} but the camera "
                f"({self.camera}) is {intr.width}x{intr.height}; add an intrinsics.json",
                item.rgb)
        depth = read_depth(item.depth, self.depth_scale)
        check_same_size(depth, item.depth, color, item.rgb)
        clean = None
        if item.clean is not None:
            clean = read_depth(item.clean, self.depth_scale)
            check_same_size(clean, item.clean, color, item.rgb)
            clean = self._undistort(clean, cv2.INTER_NEAREST)
        return RGBDFrame(
            color=self._undistort(color, cv2.INTER_LINEAR),
            depth=self._undistort(depth, cv2.INTER_NEAREST),
            intrinsics=intr.without_distortion(),
            pose=None if item.pose is None else item.pose.copy(),
            timestamp=item.stamp,
            index=index,
            depth_clean=clean,
            image_mask=self._image_mask(),
        )


def _existing(root: Path, name: str, listing: Path, line: int) -> Path:
    p = root / name
    if not p.is_file():
        raise DataError(f"image '{name}' listed here does not exist ({p})", listing, line)
    return p
