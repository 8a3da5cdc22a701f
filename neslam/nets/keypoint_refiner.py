"""NeRF-based self-supervised refinement of the keypoint detector (NeSLAM Sec. III-D).

For a keyframe (colour, depth, pose): render virtual views at perturbed poses {R, T},
drop virtual pixels whose geometry disagrees with the keyframe depth, detect keypoints in
each virtual view, carry the detections back to the keyframe through its depth and the
relative pose (the paper's ``X' = X_{R,T} < Pi(D, {R, T}, K) >``), aggregate them into
65-way cell labels and take a few optimiser steps on the detector loss L_p.

The renderer is any ``render_fn(T_wc (4, 4) float64 numpy, intrinsics) -> (color (H, W, 3),
depth (H, W))``: the neural map inside SLAM, a mesh renderer or the analytic
:func:`textured_plane_renderer` outside it.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from neslam.errors import ShapeError
from neslam.geometry import (
    Intrinsics,
    depth_consistency,
    make_pose,
    pose_inverse,
    ray_directions,
    so3_exp,
    warp_frame_depth,
)
from neslam.nets.keypoint_losses import cell_mask, detector_loss
from neslam.nets.keypoint_net import (
    CELL,
    KeypointNet,
    keypoint_map_to_labels,
    to_gray,
    topk_keypoints,
)

RenderFn = Callable[[np.ndarray, Intrinsics], tuple]


def _as_image(x, name: str, ndim: int) -> torch.Tensor:
    t = torch.as_tensor(np.asarray(x) if not torch.is_tensor(x) else x).float()
    if t.dim() != ndim:
        raise ShapeError(f"{name} must have {ndim} dims, got {tuple(t.shape)}")
    return t


def _pad8(x: torch.Tensor) -> torch.Tensor:
    H, W = x.shape[-2:]
    return F.pad(x, (0, (-W) % CELL, 0, (-H) % CELL))


class KeypointRefiner:
    """Online detector refinement from rendered virtual views of keyframes.

    Args:
        net: the :class:`KeypointNet` to refine (updated in place).
        renderer: default ``render_fn``; :meth:`refine` may pass another.
        n_views: virtual views per keyframe.
        rot_deg, trans_m: perturbation size (random axis, angle/length up to these).
        steps, lr: optimiser steps per keyframe and Adam learning rate. The optimiser lives
            as long as the refiner, so refinement accumulates over keyframes.
        threshold, nms_radius, k: detection settings for the pseudo labels.
        abs_thresh, rel_thresh: depth-consistency tolerance (metres, fraction of depth).
        seed: seeds the pose perturbations.
        train: ``"detector"`` updates the detector head only (encoder and descriptors kept),
            ``"all"`` the whole net.
    """

    def __init__(
        self,
        net: KeypointNet,
        renderer: RenderFn | None = None,
        n_views: int = 4,
        rot_deg: float = 5.0,
        trans_m: float = 0.05,
        steps: int = 5,
        lr: float = 3e-4,
        threshold: float = 0.015,
        nms_radius: int = 4,
        k: int = 400,
        abs_thresh: float = 0.02,
        rel_thresh: float = 0.01,
        seed: int = 0,
        train: str = "detector",
    ):
        if n_views < 1 or steps < 0:
            raise ValueError(f"n_views must be >= 1 and steps >= 0, got {n_views}, {steps}")
        self.net, self.renderer = net, renderer
        self.n_views, self.rot, self.trans = n_views, math.radians(rot_deg), trans_m
        self.steps = steps
        self.threshold, self.nms_radius, self.k = threshold, nms_radius, k
        self.abs_thresh, self.rel_thresh = abs_thresh, rel_thresh
        self.rng = np.random.default_rng(seed)
        if train not in ("detector", "all"):
            raise ValueError(f"train must be 'detector' or 'all', got {train!r}")
        # L_p says nothing about descriptors: updating the shared encoder with it drifts the
        # descriptors the ICP matches rely on (measured in SLAM on the synthetic room: keypoint
        # initialisation failed on 54 of 100 frames with "all", 1 without refinement)
        head = getattr(net, "det", None)  # any detector module without one is trained whole
        params = head.parameters() if train == "detector" and head is not None \
            else net.parameters()
        self.opt = torch.optim.Adam(params, lr=lr)

    def sample_perturbation(self) -> torch.Tensor:
        """A random camera-frame perturbation ``(4, 4)`` float64."""
        axis = self.rng.normal(size=3)
        w = axis / np.linalg.norm(axis) * self.rng.uniform(0.3, 1.0) * self.rot
        t = self.rng.normal(size=3)
        t = t / np.linalg.norm(t) * self.rng.uniform(0.3, 1.0) * self.trans
        R = so3_exp(torch.from_numpy(w)[None])[0]
        return make_pose(R, torch.from_numpy(t))

    @torch.no_grad()
    def make_labels(self, keyframe_color, keyframe_depth, T_wc, intrinsics: Intrinsics,
                    render_fn: RenderFn | None = None) -> dict[str, torch.Tensor]:
        """Pseudo labels of the keyframe from its virtual views.

        Returns ``labels (1, Hc, Wc)``, ``valid (1, Hc, Wc)`` (cells seen by a virtual view),
        ``heatmap (1, 1, H, W)`` aggregated and ``n_keypoints``.
        """
        render_fn = render_fn or self.renderer
        if render_fn is None:
            raise ValueError("KeypointRefiner needs a render_fn (argument or renderer=)")
        dev = next(self.net.parameters()).device
        color = _as_image(keyframe_color, "keyframe_color", 3)
        depth = _as_image(keyframe_depth, "keyframe_depth", 2)[None, None].to(dev)
        H, W = depth.shape[-2:]
        if color.shape[:2] != (H, W) or (intrinsics.height, intrinsics.width) != (H, W):
            raise ShapeError(f"keyframe colour {tuple(color.shape)}, depth {(H, W)} and "
                             f"intrinsics {intrinsics.height}x{intrinsics.width} disagree")
        T_wc = torch.as_tensor(np.asarray(T_wc, np.float64) if not torch.is_tensor(T_wc)
                               else T_wc, dtype=torch.float64)
        if not torch.isfinite(T_wc).all():
            raise ShapeError("keyframe pose T_wc is not finite")
        K = intrinsics.matrix_tensor(dev)[None]
        self.net.eval()
        num = self.net(to_gray(color).to(dev))["heatmap"]
        den = torch.ones_like(num)
        n_seen = torch.zeros_like(num)
        for _ in range(self.n_views):
            T_v = T_wc @ self.sample_perturbation()
            c_v, d_v = render_fn(T_v.numpy(), intrinsics)
            c_v = _as_image(c_v, "rendered color", 3)
            d_v = _as_image(d_v, "rendered depth", 2)[None, None].to(dev)
            T_v_kf = (pose_inverse(T_v) @ T_wc).float()[None].to(dev)
            T_kf_v = (pose_inverse(T_wc) @ T_v).float()[None].to(dev)
            heat_v = self.net(to_gray(c_v).to(dev))["heatmap"]
            # virtual pixels the keyframe depth does not confirm are unreliable renders
            ok_v = depth_consistency(d_v, depth, T_kf_v, K, self.abs_thresh,
                                     self.rel_thresh).float()
            back, inside = warp_frame_depth(torch.cat([heat_v * ok_v, ok_v], 1), depth,
                                            T_v_kf, K)
            # keyframe pixels hidden in the virtual view must not import its detections
            visible = depth_consistency(depth, d_v, T_v_kf, K, self.abs_thresh,
                                        self.rel_thresh).float()
            w = inside * visible * (back[:, 1:] > 0.999).float()
            num += back[:, :1] * w
            den += w
            n_seen += w
        heat = num / den
        uv, _ = topk_keypoints(heat, self.k, self.threshold, self.nms_radius, border=4)[0]
        kmap = torch.zeros(1, H, W, device=dev)
        kmap[0, uv[:, 1].long(), uv[:, 0].long()] = 1.0
        labels = keypoint_map_to_labels(_pad8(kmap))
        valid = cell_mask(_pad8(n_seen > 0), min_fraction=0.5)
        return {"labels": labels, "valid": valid, "heatmap": heat, "n_keypoints": len(uv)}

    def loss(self, keyframe_color, labels: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """L_p of the current net on the keyframe against labels (with graph)."""
        dev = next(self.net.parameters()).device
        gray = _pad8(to_gray(_as_image(keyframe_color, "keyframe_color", 3)).to(dev))
        return detector_loss(self.net(gray)["logits"], labels, valid)

    def refine(self, keyframe_color, keyframe_depth, T_wc, intrinsics: Intrinsics,
               render_fn: RenderFn | None = None) -> dict[str, float]:
        """One keyframe of refinement: labels from virtual views, ``steps`` updates of L_p.

        Batch-norm statistics stay frozen (eval mode): a single keyframe is no batch.
        Returns ``loss_before``, ``loss_after``, ``n_keypoints``, ``valid_cells``.
        """
        lab = self.make_labels(keyframe_color, keyframe_depth, T_wc, intrinsics, render_fn)
        self.net.eval()
        before = None
        for _ in range(self.steps):
            loss = self.loss(keyframe_color, lab["labels"], lab["valid"])
            before = loss.item() if before is None else before
            self.opt.zero_grad()
            loss.backward()
            self.opt.step()
        with torch.no_grad():
            after = self.loss(keyframe_color, lab["labels"], lab["valid"]).item()
        return {"loss_before": after if before is None else before, "loss_after": after,
                "n_keypoints": lab["n_keypoints"], "valid_cells": int(lab["valid"].sum())}


def textured_plane_renderer(texture: np.ndarray, plane_z: float = 2.0,
                            half_extent: tuple[float, float] = (2.0, 1.5)) -> RenderFn:
    """An analytic scene for tests and examples: a textured plane ``z = plane_z`` (world).

    ``texture`` ``(h, w)`` or ``(h, w, 3)`` in [0, 1] covers ``[-ex, ex] x [-ey, ey]``;
    rays that miss it or hit it from behind get depth 0 and black.
    """
    tex = np.asarray(texture, np.float32)
    tex = np.repeat(tex[..., None], 3, -1) if tex.ndim == 2 else tex
    th, tw = tex.shape[:2]
    ex, ey = half_extent

    def render(T_wc: np.ndarray, intrinsics: Intrinsics):
        T = np.asarray(T_wc, np.float64)
        d = ray_directions(intrinsics, dtype=torch.float64).numpy() @ T[:3, :3].T
        o = T[:3, 3]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (plane_z - o[2]) / d[..., 2]
        p = o + t[..., None] * d
        u = (p[..., 0] + ex) / (2 * ex) * (tw - 1)
        v = (p[..., 1] + ey) / (2 * ey) * (th - 1)
        hit = np.isfinite(t) & (t > 0) & (u >= 0) & (u <= tw - 1) & (v >= 0) & (v <= th - 1)
        color = cv2.remap(tex, np.where(hit, u, -10).astype(np.float32),
                          np.where(hit, v, -10).astype(np.float32), cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        # camera-frame z of the hit point: the rays have camera z = 1, so t is depth
        depth = np.where(hit, t, 0.0).astype(np.float32)
        return color * hit[..., None], depth

    return render


EDGE_STEP = 0.05  # relative depth range of a 3x3 window above which a warped prior is dropped


def field_render_fn(field, near: float, far: float, scale: float = 1.0, prior_from=None,
                    **render_kw) -> RenderFn:
    """``render_fn`` over a neural map: :func:`neslam.render.render_image` of ``field``.

    ``scale < 1`` renders at that fraction of the requested size and upsamples (bilinear
    colour, nearest depth, so no depth is invented across edges): rendering, not the
    detector, dominates refinement cost on a CPU.

    ``prior_from = (depth (H, W), T_wc (4, 4), intrinsics)`` of a nearby frame (the keyframe
    being refined): its depth, forward-warped into each rendered view, is the depth prior the
    surface samples follow, so those pixels need one render pass instead of
    ``prior_passes`` (only the pixels the warp leaves empty pay for the extra passes).
    """
    import torch.nn.functional as F

    from neslam.geometry import pose_inverse, splat_depth
    from neslam.render import render_image

    if not 0 < scale <= 1:
        raise ValueError(f"scale must be in (0, 1], got {scale}")

    def render(T_wc: np.ndarray, intrinsics: Intrinsics):
        dev = next(field.parameters()).device
        T = torch.as_tensor(T_wc, dtype=torch.float32, device=dev)
        W, H = intrinsics.width, intrinsics.height
        small = intrinsics if scale == 1 else intrinsics.resize(max(int(round(W * scale)), 8),
                                                                 max(int(round(H * scale)), 8))
        kw = dict(render_kw)
        if prior_from is not None:
            d_src, T_src, intr_src = prior_from
            d_src = torch.as_tensor(d_src, dtype=torch.float32, device=dev)
            T_src = torch.as_tensor(T_src, dtype=torch.float32, device=dev)
            d = splat_depth(d_src[None, None], pose_inverse(T) @ T_src,
                            intr_src.matrix_tensor(dev), small.matrix_tensor(dev),
                            (small.height, small.width))
            # near a depth edge the warp mixes the two surfaces (and a disocclusion shows the
            # foreground): no prior there, those pixels get the rendered one
            far_d = F.max_pool2d(d, 3, 1, 1)
            near_d = -F.max_pool2d(-torch.where(d > 0, d, far_d), 3, 1, 1)
            kw["prior_depth"] = torch.where(far_d - near_d < EDGE_STEP * d, d,
                                            torch.zeros_like(d))[0, 0]
        out = render_image(field, T, small, near, far, **kw)
        color, depth = out["color"].cpu(), out["depth"].cpu()
        if small is not intrinsics:
            color = F.interpolate(color.permute(2, 0, 1)[None], size=(H, W), mode="bilinear",
                                  align_corners=False)[0].permute(1, 2, 0)
            depth = F.interpolate(depth[None, None], size=(H, W), mode="nearest")[0, 0]
        return color, depth

    return render
