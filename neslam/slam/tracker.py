"""Tracking: the pose of one frame against the current map.

The pose starts from a constant-velocity guess and is refined with Adam on a right se(3)
increment (:class:`neslam.geometry.PoseParameter`) under the paper's tracking loss,
``L_D_v + lambda_1 L_c`` (Sec. III-E), on pixels from the pixel-selector hook. The map is only
read: gradients are taken w.r.t. the pose alone, so a mapper thread's ``.grad`` is untouched.

A frame fails to track when the loss turns non-finite, ends ``max_loss_ratio`` above where it
started, or the pose jumps implausibly far from the guess; the guess is then kept (logged and
counted by the caller), so a trajectory never holds a NaN pose.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import torch

from neslam.geometry import (
    PoseParameter,
    orthonormalize,
    pixel_rays,
    pose_inverse,
    se3_exp,
    se3_log,
)
from neslam.render import render_rays, sample_along_rays
from neslam.render.losses import color_l1, uncertainty_depth_loss


def constant_velocity(T_prev: torch.Tensor, T_prev2: torch.Tensor | None) -> torch.Tensor:
    """Pose guess ``(4, 4)``: repeat the last relative motion, ``T_prev (T_prev2^-1 T_prev)``."""
    if T_prev2 is None:
        return T_prev.clone()
    return orthonormalize(T_prev @ (pose_inverse(T_prev2) @ T_prev))


def pose_distance(T_a: torch.Tensor, T_b: torch.Tensor) -> tuple[float, float]:
    """Translation (m) and rotation (deg) of ``T_a^-1 T_b``."""
    xi = se3_log((pose_inverse(T_a) @ T_b)[None].double())[0]
    return float(torch.linalg.norm(T_b[:3, 3] - T_a[:3, 3])), math.degrees(float(xi[3:].norm()))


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


def gather(img: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Values of ``(H, W, ...)`` at the nearest pixels of ``uv (N, 2)``."""
    H, W = img.shape[:2]
    u = uv[:, 0].round().long().clamp(0, W - 1)
    v = uv[:, 1].round().long().clamp(0, H - 1)
    return img[v, u]


class Tracker:
    """Per-frame pose optimisation; ``cfg`` is the whole :class:`SLAMConfig`."""

    def __init__(self, cfg, lr: float, seed: int = 0, device="cpu"):
        self.cfg = cfg
        self.lr = lr
        self.gen_dev = torch.Generator(device=device).manual_seed(seed + 2)
        self.total_iters = 0
        self.total_seconds = 0.0

    @property
    def ms_per_iter(self) -> float:
        return 1000.0 * self.total_seconds / max(self.total_iters, 1)

    def loss(self, field, target: TrackTarget, uv: torch.Tensor, T_wc: torch.Tensor):
        """Tracking loss ``()`` of pose ``T_wc (4, 4)`` on pixels ``uv (N, 2)``."""
        r, t_cfg = self.cfg.render, self.cfg.tracking
        o, d = pixel_rays(uv[None], target.K, T_wc[None])
        o, d = o[0], d[0]
        D, S = gather(target.depth, uv), gather(target.std, uv)
        C = gather(target.color, uv)
        n = uv.shape[0]
        near = torch.full((n,), r.near, device=uv.device)
        t = sample_along_rays(near, torch.full_like(near, r.far), t_cfg.n_strat, t_cfg.n_surface,
                              prior_depth=D, prior_std=torch.clamp(S, min=r.surface_std_min),
                              generator=self.gen_dev, perturb=True)
        out = render_rays(field, o, d, t, "color")
        loss = t_cfg.color_weight * color_l1(out["color"], C)
        valid = D > 0
        if int(valid.sum()) >= t_cfg.min_valid_pixels:
            # NICE-SLAM's outlier rejection: residuals far above the median are occlusions or
            # unmapped surface, not pose error.
            res = (out["depth"].detach() - D).abs()
            valid &= res < 10 * res[valid].median() + 1e-6
            loss = loss + uncertainty_depth_loss(
                D[valid], out["depth_coarse"][valid], out["var_coarse"][valid],
                out["depth"][valid], out["var"][valid],
            )
        return loss

    def track(self, field, target: TrackTarget, guess: torch.Tensor, select) -> TrackResult:
        """Optimise the pose from ``guess (4, 4)``; ``select(n) -> uv (n, 2)`` picks pixels."""
        c = self.cfg.tracking
        t0 = time.perf_counter()
        param = PoseParameter(guess.detach().clone())
        opt = torch.optim.Adam([param.delta], lr=self.lr, betas=(0.9, 0.999))
        first = last = math.nan
        reason = "ok"
        it = 0
        for it in range(c.iters):
            uv = select(c.n_pixels).to(guess.device)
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
        n_done = it + 1 if c.iters else 0
        # The last iterate, not the lowest-loss one: pixels are redrawn every iteration, so
        # the lowest loss mostly marks the easiest pixel draw, often an early pose.
        with torch.no_grad():
            pose = param()[0].detach().clone()
        if reason == "ok" and math.isfinite(first) and last > c.max_loss_ratio * first:
            reason = "diverged"
        if reason == "ok":
            dt, dr = pose_distance(guess, pose)
            if dt > c.max_translation or dr > c.max_rotation_deg or not torch.isfinite(pose).all():
                reason = "jump"
        if reason != "ok":
            pose = guess.clone()
        dt_s = time.perf_counter() - t0
        self.total_iters += n_done
        self.total_seconds += dt_s
        return TrackResult(pose, reason == "ok", reason, first, last, n_done, dt_s)


def perturb_pose(T: torch.Tensor, xi) -> torch.Tensor:
    """``T exp(xi)`` for a ``(6,)`` tangent ``[v, w]`` (tests, robustness experiments)."""
    xi = torch.as_tensor(xi, dtype=T.dtype, device=T.device)
    return T @ se3_exp(xi[None])[0]
