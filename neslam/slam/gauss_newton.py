"""Gauss-Newton pose steps for tracking (``tracking.solver: gauss_newton``).

The loss is the tracker's own (:meth:`Tracker.loss`): L1 terms of rendered depth and colour,
and L_ICP in pixels. Adam moves every pose coordinate by about its lr per step whatever the
gradient says, so with the few steps tracking can afford, coordinates the loss barely
constrains wander by ``lr * sqrt(iters)`` and well-constrained ones cannot travel far. A
Gauss-Newton step instead scales each direction by its curvature: the L1 terms become
iteratively reweighted least squares (weight ``1 / max(|r|, eps)``, so Huber losses with a
small threshold), and a Levenberg-
Marquardt damping keeps the step inside the region where the linearisation holds.

The Jacobians are cheap because every rendered ray depends only on its own origin and
direction: one backward pass of the summed output w.r.t. all origins / directions gives each
ray's derivative, chained with :func:`~neslam.geometry.jacobians.ray_pose_jacobian`. L_ICP's
come from :func:`~neslam.geometry.jacobians.projection_pose_jacobian`.
"""

from __future__ import annotations

import torch

from neslam.geometry import (
    pixel_rays,
    pose_inverse,
    project,
    projection_pose_jacobian,
    ray_pose_jacobian,
    se3_exp,
)
from neslam.render import render_rays

# IRLS floors on |residual| (per term): below them a residual counts as exactly fitted,
# which keeps one near-zero residual from dominating the normal equations.
EPS_DEPTH = 0.002  # metres
EPS_COLOR = 0.01
EPS_PX = 0.25


def render_with_jacobians(field, uv: torch.Tensor, K: torch.Tensor, T_wc: torch.Tensor,
                          t: torch.Tensor, color: bool = True) -> tuple[dict, dict]:
    """Render rays through ``uv (N, 2)`` at samples ``t (N, S)`` and differentiate them.

    Returns the detached render (as :func:`render_rays`) and ``{channel: (N, C, 6)}``, the
    derivative of ``depth`` / ``depth_coarse`` (C = 1) and ``color`` (C = 3) w.r.t. the
    right increment of ``T_wc (4, 4)``. The map's parameters get no ``.grad``.
    ``color=False`` leaves ``color`` out of the Jacobians (not the render): each channel
    is one backward pass, so a colour-free loss saves three of five.
    """
    o, d = pixel_rays(uv[None], K, T_wc[None])
    o = o[0].detach().requires_grad_(True)
    d = d[0].detach().requires_grad_(True)
    with torch.enable_grad():
        out = render_rays(field, o, d, t, "color")
        channels = [out["depth"][:, None], out["depth_coarse"][:, None]]
        if color:
            channels.append(out["color"])
        Y = torch.cat(channels, -1)
        n_out = Y.shape[1]
        grads_o, grads_d = [], []
        for c in range(n_out):
            go, gd = torch.autograd.grad(Y[:, c].sum(), (o, d), retain_graph=c < n_out - 1)
            grads_o.append(go)
            grads_d.append(gd)
    d_o, d_d = ray_pose_jacobian(uv, K, T_wc)
    go, gd = torch.stack(grads_o, 1), torch.stack(grads_d, 1)  # (N, C, 3)
    J = go.to(d_o) @ d_o + gd.to(d_d) @ d_d  # (N, C, 6)
    jac = {"depth": J[:, :1], "depth_coarse": J[:, 1:2]}
    if color:
        jac["color"] = J[:, 2:]
    return {k: v.detach() for k, v in out.items()}, jac


class NormalEquations:
    """IRLS normal equations ``H (6, 6)``, ``g (6,)`` of a sum of weighted L1 terms."""

    def __init__(self, dtype=torch.float64, device="cpu"):
        self.H = torch.zeros(6, 6, dtype=dtype, device=device)
        self.g = torch.zeros(6, dtype=dtype, device=device)
        self.terms = 0

    def add_l1(self, r: torch.Tensor, J: torch.Tensor, w, eps: float) -> None:
        """Add ``sum_k w_k |r_k + J_k xi|`` for residuals ``r (M,)``, ``J (M, 6)``, weights
        ``w`` (scalar or ``(M,)``), as the reweighted quadratic ``w r^2 / (2 max(|r|, eps))``:
        L1 beyond ``eps``, least squares inside it (a Huber loss). The gradient of plain L1
        keeps its full size at a residual of zero, so steps would chatter by ``eps``-sized
        amounts around the minimum instead of settling on it."""
        if r.numel() == 0:
            return
        r, J = r.to(self.H).reshape(-1), J.to(self.H).reshape(-1, 6)
        w = torch.as_tensor(w, dtype=self.H.dtype, device=self.H.device).expand_as(r)
        W = w / r.abs().clamp_min(eps)
        self.g += (W * r) @ J
        self.H += (J * W[:, None]).t() @ J
        self.terms += 1

    def step(self, damping: float, max_translation: float, max_rotation: float) -> torch.Tensor:
        """The damped step ``xi (6,)``, ``[v, w]``, clipped to the given norms (m, rad)."""
        if self.terms == 0:
            return torch.zeros_like(self.g)
        diag = torch.diagonal(self.H)
        A = self.H + torch.diag(damping * diag + 1e-12 * diag.max().clamp_min(1e-30))
        xi = -torch.linalg.solve(A, self.g)
        if not torch.isfinite(xi).all():
            return torch.zeros_like(self.g)
        v, w = xi[:3], xi[3:]
        v = v * min(1.0, max_translation / max(float(v.norm()), 1e-12))
        w = w * min(1.0, max_rotation / max(float(w.norm()), 1e-12))
        return torch.cat([v, w])


def icp_equations(neq: NormalEquations, terms, T_wc: torch.Tensor, K: torch.Tensor,
                  weight: float, pairs_fn) -> None:
    """Add L_ICP of each :class:`KeypointTerm` in ``terms``; ``pairs_fn(term, T_cur_prev)``
    returns its kept pairs (camera points ``(P, 3)``, targets ``(P, 2)``)."""
    for k in terms:
        pts, tgt = pairs_fn(k, pose_inverse(T_wc) @ k.prev_pose.to(T_wc))
        if pts.shape[0] == 0:
            continue
        pts = pts.detach()
        r = project(pts, K.to(pts)) - tgt.to(pts)
        neq.add_l1(r, projection_pose_jacobian(pts, K.to(pts)), weight / pts.shape[0], EPS_PX)


def apply_step(T_wc: torch.Tensor, xi: torch.Tensor) -> torch.Tensor:
    """``T_wc exp(xi)`` ``(4, 4)`` in ``T_wc``'s dtype."""
    return T_wc @ se3_exp(xi[None].to(T_wc))[0]
