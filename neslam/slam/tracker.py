"""Tracking: the pose of one frame against the current map.

The pose starts from a constant-velocity guess and is refined with Adam on a right se(3)
increment (:class:`neslam.geometry.PoseParameter`), or, for keypoint frames with
``tracking.keypoint_solver: gauss_newton``, by Gauss-Newton steps on the same loss
(:mod:`neslam.slam.gauss_newton`). Two losses (Sec. III-E):

* random pixels (NICE-SLAM's tracker, the core's baseline): ``L_D_v + lambda_1 L_c`` on
  pixels from the pixel-selector hook, redrawn every iteration;
* keypoints (NeSLAM): the frame's keypoints, each with a 3x3 patch, under
  ``L_p_D_v + lambda_pD L_p_D + lambda_1 L_p_c + lambda_2 L_ICP``, where L_ICP moves the
  previous frame's keypoints into this frame with the pose being optimised.

The map is only read: gradients are taken w.r.t. the pose alone, so a mapper thread's
``.grad`` is untouched.

A frame fails to track when the loss turns non-finite, ends ``max_loss_ratio`` above where it
started, or the pose jumps implausibly far from the guess; the guess is then kept (logged and
counted by the caller), so a trajectory never holds a NaN pose.
"""

from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass

import torch

from neslam.geometry import (
    PoseParameter,
    orthonormalize,
    pixel_rays,
    pose_inverse,
    project,
)
from neslam.render import render_rays, sample_along_rays
from neslam.slam.motion import is_jump
from neslam.slam.pose_losses import (
    KeypointTerm,
    depth_inliers,
    expand_patches,
    gather,
    pose_loss,
)


@dataclass
class TrackResult:
    pose: torch.Tensor  # (4, 4)
    ok: bool
    reason: str  # "ok", "nan", "diverged", "jump", "no-map"
    loss_init: float  # first iteration
    loss_final: float  # last iteration
    iters: int
    seconds: float


@dataclass
class TrackTarget:
    """A frame as tracking sees it: colour ``(H, W, 3)``, prior depth / std ``(H, W)``."""

    color: torch.Tensor
    depth: torch.Tensor
    std: torch.Tensor
    K: torch.Tensor  # (3, 3)
    # keypoint mode: fixed tracking pixels (N, 2) (patch centres) and the ICP inputs: the
    # previous frame's term, then one per keyframe of reference (tracking.icp_keyframes)
    keypoints: torch.Tensor | None = None
    icp: KeypointTerm | None = None
    icp_refs: tuple = ()


class Tracker:
    """Per-frame pose optimisation with a run's ``tracking`` and ``render`` config sections
    (``TrackingConfig``, ``RenderConfig``)."""

    def __init__(self, tracking, render, lr: float, seed: int = 0, device="cpu"):
        self.tracking, self.render = tracking, render
        self.lr = lr
        self.gen_dev = torch.Generator(device=device).manual_seed(seed + 2)
        self.total_iters = 0
        self.total_seconds = 0.0

    @classmethod
    def from_config(cls, cfg, lr: float, seed: int = 0, device="cpu") -> Tracker:
        """The tracker of a whole ``SLAMConfig`` (it keeps its two sections only)."""
        return cls(cfg.tracking, cfg.render, lr, seed, device)

    @property
    def ms_per_iter(self) -> float:
        return 1000.0 * self.total_seconds / max(self.total_iters, 1)

    def _samples(self, D: torch.Tensor, S: torch.Tensor) -> torch.Tensor:
        """Sample distances ``(N, S)`` of tracking rays with depth prior ``D``, ``S (N,)``."""
        r, t_cfg = self.render, self.tracking
        near = torch.full_like(D, r.near)
        return sample_along_rays(near, torch.full_like(near, r.far), t_cfg.n_strat,
                                 t_cfg.n_surface, prior_depth=D,
                                 prior_std=torch.clamp(S, min=r.surface_std_min),
                                 generator=self.gen_dev, perturb=True)

    def _render(self, field, target: TrackTarget, uv: torch.Tensor, T_wc: torch.Tensor):
        o, d = pixel_rays(uv[None], target.K, T_wc[None])
        D, S = gather(target.depth, uv), gather(target.std, uv)
        stage = "color" if self.tracking.color_weight > 0 else "fine"
        return render_rays(field, o[0], d[0], self._samples(D, S), stage), D

    def loss(self, field, target: TrackTarget, uv: torch.Tensor, T_wc: torch.Tensor):
        """Tracking loss ``()`` of pose ``T_wc (4, 4)`` on pixels ``uv (N, 2)``.

        Random mode: ``L_D_v + lambda_1 L_c``. Keypoint mode (``target.keypoints`` set):
        ``uv`` are patch pixels and the loss is the patch-wise one plus ``lambda_2 L_ICP``.
        """
        out, D = self._render(field, target, uv, T_wc)
        return self.loss_of_render(out, D, gather(target.color, uv), target, T_wc)

    def loss_of_render(self, out: dict, D: torch.Tensor, C: torch.Tensor,
                       target: TrackTarget, T_wc: torch.Tensor) -> torch.Tensor:
        """:meth:`loss` of rendered rays ``out`` with depth ``D (N,)`` / colour ``C (N, 3)``."""
        t_cfg = self.tracking
        loss, keep = pose_loss(out, D, C, t_cfg.color_weight, t_cfg.min_valid_pixels)
        if keep is not None:
            if target.keypoints is not None and t_cfg.depth_weight > 0:
                loss = loss + t_cfg.depth_weight * (out["depth"][keep] - D[keep]).abs().mean()
        if t_cfg.icp_weight > 0:
            for k in self.icp_terms(target):
                loss = loss + t_cfg.icp_weight * self.icp_loss(target, T_wc, k)
        return loss

    @staticmethod
    def icp_terms(target: TrackTarget) -> list:
        return ([target.icp] if target.icp is not None else []) + list(target.icp_refs)

    def icp_pairs(self, target: TrackTarget, term: KeypointTerm, T_cur_prev: torch.Tensor):
        """The kept L_ICP pairs of ``term`` under ``T_cur_prev (4, 4)``: camera points
        ``(P, 3)`` and matched keypoints ``(P, 2)`` (:func:`keypoint_icp_pairs`)."""
        from neslam.nets.keypoint_matching import keypoint_icp_pairs

        c = self.tracking
        return keypoint_icp_pairs(term.prev_uv, term.prev_depth, term.cur_uv, T_cur_prev,
                                  target.K, max_px=c.icp_max_px, desc_prev=term.prev_desc,
                                  desc_cur=term.cur_desc, min_similarity=c.icp_min_similarity,
                                  radius=c.icp_radius if c.icp_radius > 0 else None,
                                  trim=c.icp_trim if c.icp_trim < 1 else None)

    def icp_loss(self, target: TrackTarget, T_wc: torch.Tensor,
                 term: KeypointTerm | None = None) -> torch.Tensor:
        """L_ICP (pixels) of a reference's keypoints (default: the previous frame's) moved
        by ``T_wc`` into this frame."""
        k = term if term is not None else target.icp
        pts, tgt = self.icp_pairs(target, k, pose_inverse(T_wc) @ k.prev_pose.to(T_wc))
        if pts.shape[0] == 0:
            return pts.sum() * 0.0
        return (project(pts, target.K.to(pts)) - tgt).abs().sum(-1).mean()

    def pixels(self, target: TrackTarget, select, n: int) -> torch.Tensor:
        """Tracking pixels of one iteration: keypoint patches, or ``select(n)``."""
        c = self.tracking
        if target.keypoints is None:
            return select(n)
        if not c.patch_loss or c.patch_size == 1:
            return target.keypoints
        H, W = target.depth.shape
        return expand_patches(target.keypoints, c.patch_size, W, H)

    def track(self, field, target: TrackTarget, guess: torch.Tensor, select) -> TrackResult:
        """Optimise the pose from ``guess (4, 4)``; ``select(n) -> uv (n, 2)`` picks pixels."""
        c = self.tracking
        t0 = time.perf_counter()
        gn = target.keypoints is not None and c.keypoint_solver == "gauss_newton"
        run = self._gauss_newton if gn else self._adam
        with field.frozen() if hasattr(field, "frozen") else contextlib.nullcontext():
            pose, first, last, reason, n_done = run(field, target, guess, select)
        if reason == "ok" and math.isfinite(first) and last > c.max_loss_ratio * first:
            reason = "diverged"
        if reason == "ok" and (is_jump(guess, pose, c.max_translation, c.max_rotation_deg)
                               or not torch.isfinite(pose).all()):
            reason = "jump"
        if reason != "ok":
            pose = guess.clone()
        dt_s = time.perf_counter() - t0
        self.total_iters += n_done
        self.total_seconds += dt_s
        return TrackResult(pose, reason == "ok", reason, first, last, n_done, dt_s)

    def _adam(self, field, target: TrackTarget, guess: torch.Tensor, select):
        c = self.tracking
        r = c.lr_trans_ratio
        lr = self.lr * (c.keypoint_lr_scale if target.keypoints is not None else 1.0)
        param = PoseParameter(guess.detach().clone(), scale=[r, r, r, 1.0, 1.0, 1.0])
        opt = torch.optim.Adam([param.delta], lr=lr, betas=(0.9, 0.999))
        first = last = math.nan
        reason = "ok"
        it = 0
        tail_sum, tail_n = torch.zeros_like(param.delta), 0
        for it in range(c.iters):
            # geometric decay from lr to lr * lr_decay over the iterations
            frac = it / max(c.iters - 1, 1)
            for group in opt.param_groups:
                group["lr"] = lr * c.lr_decay ** frac
            uv = self.pixels(target, select, c.n_pixels).to(guess.device)
            loss = self.loss(field, target, uv, param()[0])
            value = float(loss.detach())
            if not math.isfinite(value):
                reason = "nan"
                break
            first = value if it == 0 else first
            last = value
            (grad,) = torch.autograd.grad(loss, [param.delta])
            if not torch.isfinite(grad).all():
                reason = "nan"
                break
            param.delta.grad = grad
            opt.step()
            if it >= c.iters - c.average_iters:
                tail_sum += param.delta.detach()
                tail_n += 1
        n_done = it + 1 if c.iters else 0
        # The last iterate, not the lowest-loss one: pixels are redrawn every iteration, so
        # the lowest loss mostly marks the easiest pixel draw, often an early pose.
        with torch.no_grad():
            if tail_n:
                # Adam moves every coordinate by about lr per iteration whatever the
                # gradient size, so with few iterations and redrawn pixels the last iterate
                # jitters around the optimum; the mean of the last ones sits closer to it
                param.delta.copy_(tail_sum / tail_n)
            pose = param()[0].detach().clone()
        return pose, first, last, reason, n_done

    def _gauss_newton(self, field, target: TrackTarget, guess: torch.Tensor, select):
        """IRLS Gauss-Newton on :meth:`loss` (see :mod:`neslam.slam.gauss_newton`)."""
        from neslam.slam import gauss_newton as gn

        c = self.tracking
        T = guess.detach().clone()
        first = last = math.nan
        reason = "ok"
        it = 0
        for it in range(c.gn_iters):
            uv = self.pixels(target, select, c.n_pixels).to(guess.device)
            D, S, C = gather(target.depth, uv), gather(target.std, uv), gather(target.color, uv)
            out, jac = gn.render_with_jacobians(field, uv, target.K, T, self._samples(D, S),
                                                color=c.color_weight > 0)
            value = float(self.loss_of_render(out, D, C, target, T))
            if not math.isfinite(value) or not all(torch.isfinite(j).all() for j in jac.values()):
                reason = "nan"
                break
            first = value if it == 0 else first
            last = value
            neq = gn.NormalEquations(device=T.device)
            n = uv.shape[0]
            if c.color_weight > 0:
                neq.add_l1(out["color"] - C, jac["color"], c.color_weight / (3 * n),
                           gn.EPS_COLOR)
            keep = depth_inliers(out, D, c.min_valid_pixels)
            if keep is not None:
                nk = int(keep.sum())
                s_c = out["var_coarse"][keep].clamp_min(0).sqrt() + 1e-3
                s_f = out["var"][keep].clamp_min(0).sqrt() + 1e-3
                w_f = 1.0 / (nk * s_f)
                if c.depth_weight > 0:
                    w_f = w_f + c.depth_weight / nk
                neq.add_l1((out["depth_coarse"] - D)[keep], jac["depth_coarse"][keep],
                           1.0 / (nk * s_c), gn.EPS_DEPTH)
                neq.add_l1((out["depth"] - D)[keep], jac["depth"][keep], w_f, gn.EPS_DEPTH)
            if c.icp_weight > 0:
                gn.icp_equations(neq, self.icp_terms(target), T, target.K, c.icp_weight,
                                 lambda k, T_cp: self.icp_pairs(target, k, T_cp))
            xi = neq.step(c.gn_damping, c.gn_max_step_m, math.radians(c.gn_max_step_deg))
            T = orthonormalize(gn.apply_step(T, xi))
        n_done = it + 1 if c.gn_iters else 0
        return T.detach().clone(), first, last, reason, n_done
