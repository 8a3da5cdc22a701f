"""Bundle adjustment of the mapping window's keyframe poses (``mapping.pose_lr`` > 0).

The mapper builds its rays from :meth:`WindowPoses.poses`, so they carry the poses' gradient;
the poses descend the tracking loss of the rendered rays (see ``Mapper.optimize`` for why not
the mapping loss) with Adam moments that each keyframe keeps from one mapping call to the
next. Frame 0 stays fixed: it anchors the map.
"""

from __future__ import annotations

import torch

from neslam.geometry import PoseParameter, orthonormalize, pose_distance


def adam_step(moments: list, grad: torch.Tensor, lr: float, betas=(0.9, 0.999),
              eps: float = 1e-8) -> torch.Tensor:
    """Adam's step ``(B, 6)`` for gradients ``(B, 6)``, one step count per row.

    ``moments`` = ``[m (B, 6), v (B, 6), steps (B,)]``, updated in place. Kept across mapping
    calls: a fresh Adam's first steps are ``lr * sign(grad)`` whatever the gradient's noise,
    and a keyframe gets only a few steps per call from a few tens of rays, so a fresh
    optimiser per call walks every pose by ~lr per step. Carried moments let a pose whose
    gradient keeps changing sign settle.
    """
    b1, b2 = betas
    m, v, n = moments
    n = n + 1
    m = b1 * m + (1 - b1) * grad
    v = b2 * v + (1 - b2) * grad ** 2
    moments[:] = [m, v, n]
    m_hat = m / (1 - b1 ** n)[:, None]
    v_hat = v / (1 - b2 ** n)[:, None]
    return lr * m_hat / (v_hat.sqrt() + eps)


class WindowPoses:
    """The poses of a run's keyframes under bundle adjustment, one window at a time.

    ``begin(window)`` -> ``poses()`` (in the rays) -> ``step(grad)`` per iteration ->
    ``finish()``, which writes the refined poses into the keyframes and returns them.
    """

    def __init__(self, lr: float):
        self.lr = lr
        self._moments: dict = {}  # frame index -> (m (6,), v (6,), steps)
        self._window: list = []
        self.updates = 0  # keyframe poses written
        self.shift_m = 0.0  # summed over the updates
        self.shift_deg = 0.0

    @staticmethod
    def movable(window: list) -> list[bool]:
        """Which keyframes of ``window`` may move: all but the first frame, which fixes the
        world frame."""
        return [kf.index != 0 for kf in window]

    def begin(self, window: list) -> bool:
        """Start refining ``window`` (keyframes); False when none of them may move."""
        self._window = list(window)
        self._free = torch.tensor(self.movable(window))
        if not bool(self._free.any()):
            self._window = []
            return False
        T = torch.stack([kf.pose.detach() for kf in window])
        self._param = PoseParameter(T)
        self._free = self._free.to(T.device)
        zero = torch.zeros(6, dtype=T.dtype, device=T.device)
        kept = [self._moments.get(kf.index, (zero, zero, 0.0)) for kf in window]
        self._state = [torch.stack([k[0] for k in kept]), torch.stack([k[1] for k in kept]),
                       torch.tensor([k[2] for k in kept], dtype=T.dtype, device=T.device)]
        return True

    @property
    def delta(self) -> torch.Tensor:
        """The right se(3) increments ``(B, 6)`` the poses' gradient is taken w.r.t."""
        return self._param.delta

    def poses(self) -> torch.Tensor:
        """Current poses ``(B, 4, 4)`` of the window, differentiable w.r.t. :attr:`delta`."""
        return self._param()

    @torch.no_grad()
    def step(self, grad: torch.Tensor) -> None:
        """One Adam step from ``grad (B, 6)``; fixed poses get a zero gradient, hence no step."""
        grad = torch.where(self._free[:, None], grad, torch.zeros_like(grad))
        self._param.delta -= adam_step(self._state, grad, self.lr)

    def finish(self) -> dict:
        """Write the refined poses into the keyframes; ``{frame index: pose (4, 4)}`` of
        those that moved."""
        if not self._window:
            return {}
        with torch.no_grad():
            new = orthonormalize(self._param())
        moved = {}
        for b, (kf, T) in enumerate(zip(self._window, new)):
            self._moments[kf.index] = (self._state[0][b], self._state[1][b],
                                       float(self._state[2][b]))
            if not bool(self._free[b]) or not torch.isfinite(T).all():
                continue
            T = T.to(kf.pose.dtype)
            dt, dr = pose_distance(kf.pose, T)
            kf.pose = moved[kf.index] = T
            self.updates += 1
            self.shift_m += dt
            self.shift_deg += dr
        self._window = []
        return moved
