"""Trajectory plots (PNG, matplotlib Agg): an estimate against ground truth, seen from the top and
the side, its ATE over time and its RPE; used by ``neslam eval traj --plot`` and report.html."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from neslam.io_utils import atomic_write_bytes


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    _pyplot().close(fig)
    return buf.getvalue()


def view_axes(positions: np.ndarray) -> np.ndarray:
    """``(3, 3)`` rows: the principal axes of ``(N, 3)`` positions, widest first; a camera
    path is widest in the floor plane, so rows 0-1 give a top view and 0, 2 a side view."""
    p = positions - positions.mean(0)
    _, _, vt = np.linalg.svd(p if len(p) >= 3 else np.eye(3), full_matrices=True)
    return vt


def trajectory_views(est: np.ndarray, gt: np.ndarray | None = None) -> bytes:
    """Top and side views of estimated ``(N, 3)`` positions (and aligned GT) as one PNG."""
    plt = _pyplot()
    ref = gt if gt is not None else est
    axes, centre = view_axes(ref), ref.mean(0)
    fig, ax = plt.subplots(1, 2, figsize=(10, 4.5))
    for a, (i, j, name) in zip(ax, ((0, 1, "top"), (0, 2, "side"))):
        for pts, label, style in ((gt, "ground truth", "k-"), (est, "estimate", "C1-")):
            if pts is None:
                continue
            q = (pts - centre) @ axes.T
            a.plot(q[:, i], q[:, j], style, lw=1.2, label=label)
        a.set_title(f"{name} view")
        a.set_xlabel(f"axis {i + 1} (m)")
        a.set_ylabel(f"axis {j + 1} (m)")
        a.set_aspect("equal", adjustable="datalim")
        a.grid(alpha=0.3)
    ax[0].legend(loc="best")
    return _png(fig)


def error_over_time(t: np.ndarray, ate_m: np.ndarray, rpe: tuple | None = None,
                    unit: str = "time (s)") -> bytes:
    """ATE ``(N,)`` metres over time ``(N,)`` s, and RPE ``(t (M,), trans m, rot deg)``."""
    plt = _pyplot()
    fig, ax = plt.subplots(1, 2 if rpe is not None else 1, figsize=(10, 3.5), squeeze=False)
    ax = ax[0]
    ax[0].plot(t - t[0], 100 * ate_m, "C3-", lw=1)
    ax[0].set_title(f"ATE over time (RMSE {100 * np.sqrt(np.mean(ate_m ** 2)):.2f} cm)")
    ax[0].set_xlabel(unit)
    ax[0].set_ylabel("cm")
    ax[0].grid(alpha=0.3)
    if rpe is not None:
        tr, trans, rot = rpe
        ax[1].plot(tr - t[0], 100 * trans, "C0-", lw=1, label="translation (cm)")
        ax[1].plot(tr - t[0], rot, "C2-", lw=1, label="rotation (deg)")
        ax[1].set_title("RPE")
        ax[1].set_xlabel(unit)
        ax[1].legend(loc="best")
        ax[1].grid(alpha=0.3)
    return _png(fig)


def write_trajectory_plot(path: str | Path, res: dict, gt_poses, est_poses,
                          stamps=None) -> None:
    """``neslam eval traj --plot``: both figures of an evaluation, stacked in one PNG (evo's
    ``--plot``), from associated ``(N, 4, 4)`` poses and ``evaluate_trajectory``'s result."""
    import cv2

    from neslam.eval.trajectory import align_trajectory

    gt, est = np.asarray(gt_poses), np.asarray(est_poses)
    aligned, _ = align_trajectory(gt, est, res.get("align", "se3"))
    err = np.linalg.norm(aligned[:, :3, 3] - gt[:, :3, 3], axis=1)
    t = np.arange(len(gt), dtype=np.float64) if stamps is None else np.asarray(stamps, float)
    imgs = [cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_COLOR) for b in (
        trajectory_views(aligned[:, :3, 3], gt[:, :3, 3]),
        error_over_time(t, err, unit="frame" if stamps is None else "time (s)"))]
    w = max(i.shape[1] for i in imgs)
    imgs = [cv2.copyMakeBorder(i, 0, 0, 0, w - i.shape[1], cv2.BORDER_CONSTANT,
                               value=(255, 255, 255)) for i in imgs]
    ok, buf = cv2.imencode(".png", np.vstack(imgs))
    atomic_write_bytes(path, buf.tobytes())
