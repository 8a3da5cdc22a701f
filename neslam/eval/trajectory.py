"""Trajectory metrics: timestamp association, ATE, RPE and the static-camera score.

Pure float64 numpy math, no file I/O (see :mod:`neslam.eval.cli`). The definitions follow
evo (``evo_ape`` / ``evo_rpe``) so that numbers can be compared with published results:

* association pairs each pose of the *shorter* trajectory with the nearest stamp of the
  longer one within ``max_dt`` (evo's ``nearest_time`` sync);
* ATE is the translation error ``|t_est - t_gt|`` after Umeyama alignment of the positions;
* RPE uses ``E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)`` over consecutive, non-overlapping pairs
  ``(0, d), (d, 2d), ...``; translation error ``|t(E)|``, rotation error ``angle(R(E))``.

Poses are camera-to-world ``(N, 4, 4)``; positions ``(N, 3)`` are accepted where only
positions matter (ATE, static score).
"""

from __future__ import annotations

import numpy as np
import torch

from neslam.errors import DataError, ShapeError
from neslam.geometry import apply_similarity, relative_pose, so3_log, umeyama

ALIGNMENTS = ("se3", "sim3", "none")
STAT_KEYS = ("rmse", "mean", "median", "max", "min", "std")


def _stats(err: np.ndarray) -> dict:
    """evo's statistics of an error vector (std is the population std, as numpy's)."""
    return {
        "rmse": float(np.sqrt(np.mean(err**2))),
        "mean": float(np.mean(err)),
        "median": float(np.median(err)),
        "max": float(np.max(err)),
        "min": float(np.min(err)),
        "std": float(np.std(err)),
        "n": int(err.size),
    }


def _as_poses(x, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 3 or x.shape[1:] != (4, 4):
        raise ShapeError(f"{name} must be (N, 4, 4) poses, got {x.shape}")
    _check_finite(x, name)
    return x


def _as_positions(x, name: str) -> np.ndarray:
    """``(N, 3)`` positions from ``(N, 3)`` positions or ``(N, 4, 4)`` poses."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 3 and x.shape[1:] == (4, 4):
        x = x[:, :3, 3]
    elif x.ndim != 2 or x.shape[1] != 3:
        raise ShapeError(f"{name} must be (N, 4, 4) poses or (N, 3) positions, got {x.shape}")
    _check_finite(x, name)
    return x


def _check_finite(x: np.ndarray, name: str) -> None:
    bad = ~np.isfinite(x.reshape(len(x), -1)).all(axis=1)
    if bad.any():
        raise ShapeError(f"{name}: pose {int(np.flatnonzero(bad)[0])} is not finite "
                         f"({int(bad.sum())} non-finite in total)")


def associate(t_ref, t_est, max_dt: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Match timestamps as evo's ``nearest_time`` sync does.

    Each stamp of the shorter sequence is paired with the nearest stamp of the longer one if
    ``|dt| <= max_dt`` (ties go to the earlier stamp). A stamp of the longer sequence may be
    used twice, as in evo.

    Args:
        t_ref: ``(N,)`` reference stamps (s). t_est: ``(M,)`` estimate stamps (s).

    Returns:
        ``(idx_ref (K,), idx_est (K,))`` int arrays, ordered along the shorter sequence.
    """
    t_ref = np.asarray(t_ref, dtype=np.float64).reshape(-1)
    t_est = np.asarray(t_est, dtype=np.float64).reshape(-1)
    if not (np.isfinite(t_ref).all() and np.isfinite(t_est).all()):
        raise ShapeError("timestamps must be finite")
    if max_dt < 0:
        raise ValueError(f"max_dt must be >= 0, got {max_dt}")
    swap = len(t_est) > len(t_ref)  # evo iterates over the shorter trajectory
    short, long_ = (t_ref, t_est) if swap else (t_est, t_ref)
    if len(short) == 0 or len(long_) == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty
    if np.all(np.diff(long_) >= 0):
        hi = np.clip(np.searchsorted(long_, short, side="right"), 0, len(long_) - 1)
        lo = hi - 1
        d_hi = long_[hi] - short
        d_lo = np.where(lo >= 0, short - long_[np.maximum(lo, 0)], np.inf)
        take_hi = (d_hi <= max_dt) & (d_hi < d_lo)
        take_lo = ~take_hi & (d_lo <= max_dt) & (d_lo <= d_hi)
        # Past the last stamp `hi` is clamped and d_hi < 0: evo keeps such a match only within
        # max_dt of the ends, hence its explicit range test.
        in_range = (short >= long_[0] - max_dt) & (short <= long_[-1] + max_dt)
        ok = (take_hi | take_lo) & in_range
        idx_long = np.where(take_hi, hi, lo)[ok]
        idx_short = np.flatnonzero(ok)
    else:
        diffs = np.abs(long_[None, :] - short[:, None])
        best = np.argmin(diffs, axis=1)
        ok = diffs[np.arange(len(short)), best] <= max_dt
        idx_short, idx_long = np.flatnonzero(ok), best[ok]
    idx_short = idx_short.astype(np.int64)
    idx_long = idx_long.astype(np.int64)
    return (idx_short, idx_long) if swap else (idx_long, idx_short)


def align_trajectory(gt_poses, est_poses, method: str = "se3") -> tuple[np.ndarray, dict]:
    """Align estimated poses to GT with Umeyama on positions (est -> gt).

    Returns:
        ``(aligned est (N, 4, 4), {"scale", "R" (3, 3), "t" (3,)})``.
    """
    if method not in ALIGNMENTS:
        raise ValueError(f"align must be one of {ALIGNMENTS}, got '{method}'")
    gt = _as_poses(gt_poses, "gt_poses")
    est = _as_poses(est_poses, "est_poses")
    if len(gt) != len(est):
        raise ShapeError(f"gt and est need the same number of poses, got {len(gt)} and {len(est)}")
    if method == "none":
        return est.copy(), {"scale": 1.0, "R": np.eye(3), "t": np.zeros(3)}
    s, R, t = umeyama(est[:, :3, 3], gt[:, :3, 3], with_scale=method == "sim3")
    return apply_similarity(s, R, t, est), {"scale": float(s), "R": R, "t": t}


def ate(gt_poses, est_poses, align: str = "se3") -> dict:
    """Absolute trajectory error (m) of associated poses after alignment.

    Args:
        gt_poses, est_poses: ``(N, 4, 4)`` poses or ``(N, 3)`` positions, already associated.
        align: ``"se3"`` (RGB-D), ``"sim3"`` (monocular, scale corrected) or ``"none"``.

    Returns:
        ``dict(rmse, mean, median, max, min, std, n, scale)``.
    """
    if align not in ALIGNMENTS:
        raise ValueError(f"align must be one of {ALIGNMENTS}, got '{align}'")
    gt = _as_positions(gt_poses, "gt_poses")
    est = _as_positions(est_poses, "est_poses")
    if len(gt) != len(est):
        raise ShapeError(f"gt and est need the same number of poses, got {len(gt)} and {len(est)}")
    if len(gt) == 0:
        raise ShapeError("ATE needs at least one pose pair")
    s = 1.0
    if align != "none":
        s, R, t = umeyama(est, gt, with_scale=align == "sim3")
        est = s * est @ R.T + t
    out = _stats(np.linalg.norm(est - gt, axis=1))
    out["scale"] = float(s)
    return out


def rpe_pairs(n: int, delta: float = 1, unit: str = "frames", stamps=None,
              all_pairs: bool = False) -> np.ndarray:
    """Index pairs ``(P, 2)`` for RPE.

    ``unit="frames"``: evo's ``--delta_unit f`` pairs ``(0, d), (d, 2d), ...`` (or every
    ``(i, i + d)`` with ``all_pairs``). ``unit="seconds"`` (not in evo): the next pair starts
    where the previous ended, at the first stamp at least ``delta`` s later.
    """
    if unit == "frames":
        d = int(delta)
        if d != delta or d < 1:
            raise ValueError(f"RPE delta in frames must be a positive integer, got {delta}")
        starts = np.arange(n - d) if all_pairs else np.arange(0, n, d)[:-1]
        starts = starts[starts + d < n]
        return np.stack([starts, starts + d], axis=1).astype(np.int64)
    if unit == "seconds":
        if stamps is None:
            raise ValueError("RPE with unit='seconds' needs the timestamps")
        if not delta > 0:
            raise ValueError(f"RPE delta in seconds must be > 0, got {delta}")
        stamps = np.asarray(stamps, dtype=np.float64).reshape(-1)
        if len(stamps) != n:
            raise ShapeError(f"{len(stamps)} timestamps for {n} poses")
        # Float stamps: a pair exactly delta apart must not be missed by rounding.
        ends = np.searchsorted(stamps, stamps + delta - 1e-9, side="left")
        if all_pairs:
            i = np.flatnonzero(ends < n)
            return np.stack([i, ends[i]], axis=1).astype(np.int64)
        pairs, i = [], 0
        while i < n and ends[i] < n:
            pairs.append((i, int(ends[i])))
            i = int(ends[i])
        return np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    raise ValueError(f"RPE unit must be 'frames' or 'seconds', got '{unit}'")


def relative_errors(gt_poses, est_poses, pairs) -> tuple[np.ndarray, np.ndarray]:
    """Per-pair RPE: translation ``(P,)`` (m) and rotation ``(P,)`` (deg)."""
    gt = torch.from_numpy(_as_poses(gt_poses, "gt_poses"))
    est = torch.from_numpy(_as_poses(est_poses, "est_poses"))
    pairs = torch.as_tensor(np.asarray(pairs, dtype=np.int64).reshape(-1, 2))
    i, j = pairs[:, 0], pairs[:, 1]
    E = relative_pose(relative_pose(gt[i], gt[j]), relative_pose(est[i], est[j]))
    trans = E[:, :3, 3].norm(dim=-1).numpy()
    rot = np.rad2deg(so3_log(E[:, :3, :3]).norm(dim=-1).numpy())
    return trans, rot


def rpe(gt_poses, est_poses, delta: float = 1, unit: str = "frames", stamps=None,
        all_pairs: bool = False) -> dict:
    """Relative pose error of associated poses (evo ``evo_rpe`` definitions).

    Args:
        gt_poses, est_poses: ``(N, 4, 4)`` associated poses (align first for Sim(3)).
        delta, unit, stamps, all_pairs: pair selection, see :func:`rpe_pairs`.

    Returns:
        ``dict(trans_rmse, trans_mean, ..., trans_std (m), rot_rmse, ..., rot_std (deg), n)``.
    """
    gt = _as_poses(gt_poses, "gt_poses")
    est = _as_poses(est_poses, "est_poses")
    if len(gt) != len(est):
        raise ShapeError(f"gt and est need the same number of poses, got {len(gt)} and {len(est)}")
    pairs = rpe_pairs(len(gt), delta, unit, stamps, all_pairs)
    if len(pairs) == 0:
        raise ShapeError(f"no pose pairs {delta} {unit} apart among {len(gt)} poses")
    trans, rot = relative_errors(gt, est, pairs)
    out = {"n": int(len(pairs)), "delta": delta, "unit": unit}
    for prefix, err in (("trans", trans), ("rot", rot)):
        st = _stats(err)
        out.update({f"{prefix}_{k}": st[k] for k in STAT_KEYS})
    return out


def static_camera_ate(gt_poses) -> float:
    """ATE (m) of a camera that never moves: RMS distance of GT positions to their centroid.

    Under SE(3) alignment a constant estimate lands on the GT centroid, so an ATE near this
    value means the tracker did no better than standing still.
    """
    p = _as_positions(gt_poses, "gt_poses")
    if len(p) == 0:
        raise ShapeError("static_camera_ate needs at least one pose")
    return float(np.sqrt(np.mean(np.sum((p - p.mean(0)) ** 2, axis=1))))


def evaluate_trajectory(gt_stamps, gt_poses, est_stamps, est_poses, align: str = "se3",
                        max_dt: float = 0.02, rpe_delta: float = 1, rpe_unit: str = "frames",
                        static_ratio: float = 0.1, rpe_all_pairs: bool = False) -> dict:
    """Associate, align and score an estimated trajectory against GT.

    GT poses that are NaN (missing GT, as ``RGBDDataset.gt_poses()`` gives) are dropped; a
    non-finite estimate is an error. RPE is computed on the aligned estimate, so Sim(3)
    alignment also corrects the scale of relative motions (as ``evo_rpe -as``), on
    consecutive pairs; with ``rpe_all_pairs`` also on every pair ``rpe_delta`` apart (as
    ``evo_rpe --all_pairs``), as ``rpe_all_pairs``.

    Returns:
        ``dict(ate, rpe, rpe_all_pairs, static_ate, n_matched, n_gt, n_est, align, scale,
        nothing_tracked)`` (``rpe_all_pairs`` None unless asked); ``nothing_tracked`` is True
        when ATE RMSE >= (1 - static_ratio) * static_ate.
    """
    gt_stamps = np.asarray(gt_stamps, dtype=np.float64).reshape(-1)
    est_stamps = np.asarray(est_stamps, dtype=np.float64).reshape(-1)
    gt = np.asarray(gt_poses, dtype=np.float64)
    if gt.ndim != 3 or gt.shape[1:] != (4, 4) or len(gt) != len(gt_stamps):
        raise ShapeError(f"need (N,) GT stamps and (N, 4, 4) GT poses, got {gt_stamps.shape} "
                         f"and {gt.shape}")
    est = _as_poses(est_poses, "est_poses")
    if len(est) != len(est_stamps):
        raise ShapeError(f"{len(est_stamps)} estimate stamps for {len(est)} poses")
    keep = np.isfinite(gt.reshape(len(gt), -1)).all(axis=1)
    gt_stamps, gt = gt_stamps[keep], gt[keep]
    i_gt, i_est = associate(gt_stamps, est_stamps, max_dt)
    if len(i_gt) < 3:
        raise DataError(f"only {len(i_gt)} estimated poses lie within {max_dt} s of a "
                        f"ground-truth pose; need >= 3 (check the timestamps)")
    gt_m, est_m = gt[i_gt], est[i_est]
    ate_res = ate(gt_m, est_m, align=align)
    est_aligned, tf = align_trajectory(gt_m, est_m, align)
    try:
        rpe_res = rpe(gt_m, est_aligned, rpe_delta, rpe_unit, stamps=gt_stamps[i_gt])
        every = (rpe(gt_m, est_aligned, rpe_delta, rpe_unit, stamps=gt_stamps[i_gt],
                     all_pairs=True) if rpe_all_pairs else None)
    except ShapeError:
        rpe_res = every = None  # too few poses for this delta; ATE is still meaningful
    static = static_camera_ate(gt_m)
    return {
        "ate": ate_res,
        "rpe": rpe_res,
        "rpe_all_pairs": every,
        "static_ate": static,
        "n_matched": int(len(i_gt)),
        "n_gt": int(len(gt)),
        "n_est": int(len(est)),
        "align": align,
        "scale": tf["scale"],
        "nothing_tracked": bool(ate_res["rmse"] >= (1.0 - static_ratio) * static),
    }
