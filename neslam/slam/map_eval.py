"""Honest map metrics (the NICE-SLAM / Co-SLAM protocol): the map seen from poses spread over
the run, most of them not keyframes (the caller reports how many are).

Depth L1 and PSNR are rendered from the field alone at poses spread over the sequence: each
ray first finds its surface by coarse-to-fine sampling of the field (``render_image`` without
a prior), so no input depth places a sample. The mesh is ray-cast at the same poses for its
depth L1, and its floater share is the surface area lying in space a keyframe saw through.
Views are rendered on every ``step``-th pixel (``Intrinsics.subsample``): the metrics are means
over pixels, and a full 320x240 coarse-to-fine render costs seconds per view on a CPU.
"""

from __future__ import annotations

import numpy as np
import torch
import trimesh

from neslam.eval.floaters import floater_share
from neslam.eval.image import psnr
from neslam.geometry import make_intersector, render_mesh_depth
from neslam.render import render_image


def eval_indices(indices: list[int], n: int) -> list[int]:
    """Up to ``n`` frame indices spread evenly over ``indices`` (first and last included)."""
    if n <= 0 or not indices:
        return []
    pos = np.linspace(0, len(indices) - 1, min(n, len(indices))).round().astype(int)
    return sorted({indices[p] for p in pos})


def eval_pixels(img, step: int) -> np.ndarray:
    """The pixels of ``(H, W, ...)`` that a view is scored on: every ``step``-th, from the
    centre of the first ``step x step`` cell (the pixels of ``Intrinsics.subsample(step)``)."""
    o = step // 2
    return np.asarray(img)[o::step, o::step]


def _abs_err_cm(pred: np.ndarray, ref: np.ndarray, mask: np.ndarray) -> tuple[float, int]:
    """Summed |pred - ref| (cm) over ``mask`` and its pixel count."""
    return float(np.abs(pred[mask] - ref[mask]).sum() * 100.0), int(mask.sum())


class MapEvaluator:
    """Accumulates the honest metrics view by view; :meth:`summary` gives the means.

    Depth errors are pooled over all pixels with a reference depth (one mean over every view),
    PSNR is the mean of the per-view PSNRs, as NICE-SLAM reports it. With ``field=None`` only
    the mesh is scored (e.g. a TSDF mesh beside the neural one).
    """

    def __init__(self, field, mesh: trimesh.Trimesh | None, near: float, far: float,
                 step: int = 4, n_strat: int = 32, n_surface: int = 16, passes: int = 3,
                 chunk: int = 4096):
        self.field, self.mesh = field, mesh
        self.near, self.far, self.step = near, far, int(step)
        self.n_strat, self.n_surface, self.passes, self.chunk = n_strat, n_surface, passes, chunk
        self._ray = make_intersector(mesh)[0] if mesh is not None and len(mesh.faces) else None
        self.sums = {"field": [0.0, 0], "mesh": [0.0, 0], "ref": 0}
        self.psnrs: list[float] = []
        self.views: list[int] = []

    def render(self, T_wc: np.ndarray, intrinsics) -> dict:
        """The field rendered at ``T_wc`` on every ``step``-th pixel: ``color``, ``depth``,
        ``std`` (float64 arrays). Reads nothing it writes, so views may render side by side
        in threads (:meth:`view` then takes the result)."""
        r = render_image(self.field, torch.as_tensor(T_wc).float(),
                         intrinsics.subsample(self.step), self.near, self.far,
                         chunk=self.chunk, n_strat=self.n_strat, n_surface=self.n_surface,
                         prior_passes=self.passes)
        return {k: r[k].cpu().numpy().astype(np.float64) for k in ("color", "depth", "std")}

    def view(self, index: int, T_wc: np.ndarray, intrinsics, color: np.ndarray,
             ref_depth: np.ndarray, rendered: dict | None = None,
             image_mask: np.ndarray | None = None) -> dict:
        """Score the field (and cast the mesh) at ``T_wc`` against the frame's colour
        ``(H, W, 3)`` and reference depth ``(H, W)`` (0 = none); returns the render (empty
        without a field). ``rendered``: this view's :meth:`render`, when already made.
        ``image_mask (H, W)``: PSNR only over the pixels that hold image (the undistorted
        image's border holds none)."""
        s = self.step
        intr = intrinsics.subsample(s)
        col = eval_pixels(np.asarray(color, dtype=np.float64), s)
        shows = (np.ones(col.shape[:2], bool) if image_mask is None
                 else eval_pixels(np.asarray(image_mask, dtype=bool), s))
        ref = eval_pixels(np.nan_to_num(np.asarray(ref_depth, dtype=np.float64)), s)
        have = ref > 0
        self.sums["ref"] += int(have.sum())
        out: dict = {}
        if self.field is not None:
            out = rendered if rendered is not None else self.render(T_wc, intrinsics)
            e, n = _abs_err_cm(out["depth"], ref, have)
            self.sums["field"][0] += e
            self.sums["field"][1] += n
            self.psnrs.append(psnr(np.clip(out["color"], 0, 1)[shows], col[shows]))
        if self._ray is not None:
            md = render_mesh_depth(self.mesh, np.asarray(T_wc, dtype=np.float64), intr,
                                   self._ray)
            e, n = _abs_err_cm(md, ref, have & (md > 0))
            self.sums["mesh"][0] += e
            self.sums["mesh"][1] += n
        self.views.append(int(index))
        return out

    def summary(self) -> dict:
        fe, fn = self.sums["field"]
        me, mn = self.sums["mesh"]
        n_ref = max(self.sums["ref"], 1)
        out = {"n_views": len(self.views), "views": list(self.views), "pixel_step": self.step}
        if self.field is not None:
            out["depth_l1_cm"] = fe / fn if fn else float("nan")
            out["psnr_db"] = float(np.mean(self.psnrs)) if self.psnrs else float("nan")
        if self._ray is not None:
            # over the pixels the mesh covers; mesh_hit_pct says how many those are
            out["mesh_depth_l1_cm"] = me / mn if mn else float("nan")
            out["mesh_hit_pct"] = 100.0 * mn / n_ref
        return out


def mesh_floaters(mesh: trimesh.Trimesh, keyframes, tol: float = 0.05, seed: int = 0) -> float:
    """Floater share (% of area) of ``mesh`` against the keyframes' depth (the observed
    depth prior D) at their poses."""
    if not keyframes or len(mesh.faces) == 0:
        return float("nan")
    poses = torch.stack([kf.pose.detach().float().cpu() for kf in keyframes])
    depths = torch.stack([kf.depth.detach().float().cpu() for kf in keyframes])
    return floater_share(mesh, poses, depths, keyframes[0].intrinsics, tol, seed=seed)
