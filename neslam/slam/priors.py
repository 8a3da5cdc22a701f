"""The two hooks later issues plug into: the depth prior (D, S) and the tracking pixel selector.

``depth_prior(frame) -> (D, S)``: ``(H, W)`` float32 tensors, D in metres (0 = no prior),
S the standard deviation of D (metres, 0 where D is 0). The default is the raw sensor depth
with a sensor-model S; the depth-completion network replaces it with a learned (D, S).

``pixel_selector(frame, n) -> (N, 2)`` float pixel coordinates ``(u, v)``. The default draws
uniformly among the pixels with valid depth; the keypoint tracker replaces it.
"""

from __future__ import annotations

import logging
from typing import Callable

import numpy as np
import torch

from neslam.data.frame import RGBDFrame
from neslam.errors import ShapeError

DepthPrior = Callable[[RGBDFrame], tuple[torch.Tensor, torch.Tensor]]
PixelSelector = Callable[[RGBDFrame, int], torch.Tensor]
log = logging.getLogger("neslam.slam")


def sensor_depth_std(
    depth: torch.Tensor,
    a: float = 0.0012,
    b: float = 0.0019,
    z0: float = 0.4,
    scale: float = 1.0,
    floor: float = 0.0,
) -> torch.Tensor:
    """Axial noise std ``(H, W)`` of a structured-light sensor: ``scale * (a + b (z - z0)^2)``.

    Nguyen, Izadi, Lovell, "Modeling Kinect Sensor Noise" (3DIMPVT 2012). Clamped below by
    ``floor``; 0 where the depth is missing.
    """
    s = torch.clamp(scale * (a + b * (depth - z0) ** 2), min=floor)
    return torch.where(depth > 0, s, torch.zeros_like(s))


def clean_depth(depth: np.ndarray | torch.Tensor) -> torch.Tensor:
    """``(H, W)`` float32 tensor with NaN / inf / negative readings set to 0 (missing)."""
    d = torch.as_tensor(np.asarray(depth, dtype=np.float32))
    if d.dim() != 2:
        raise ShapeError(f"depth must be (H, W), got {tuple(d.shape)}")
    return torch.where(torch.isfinite(d) & (d > 0), d, torch.zeros_like(d))


class SensorDepthPrior:
    """Default prior: raw depth, S from :func:`sensor_depth_std`."""

    def __init__(self, a=0.0012, b=0.0019, z0=0.4, scale=1.0, floor=0.01):
        self.a, self.b, self.z0, self.scale, self.floor = a, b, z0, scale, floor

    def __call__(self, frame: RGBDFrame) -> tuple[torch.Tensor, torch.Tensor]:
        d = clean_depth(frame.depth)
        return d, sensor_depth_std(d, self.a, self.b, self.z0, self.scale, self.floor)


class ConstantDepthPrior:
    """Raw depth with one S everywhere (a simpler baseline for the ablation)."""

    def __init__(self, std: float = 0.02):
        self.std = std

    def __call__(self, frame: RGBDFrame) -> tuple[torch.Tensor, torch.Tensor]:
        d = clean_depth(frame.depth)
        return d, torch.where(d > 0, torch.full_like(d, self.std), torch.zeros_like(d))


class NetworkDepthPrior:
    """The shipped depth completion net as the SLAM prior, S floored like the sensor prior's.

    With ``cfg.online``, :meth:`update` takes one step of the net on a frame against depth
    rendered from the map (sampled pixels only: a full render costs seconds on a CPU).
    A frame with too little depth for the net (under ``min_valid`` of its pixels) gets the
    sensor prior instead; such frames are logged and counted in ``fallbacks``.
    """

    def __init__(self, cfg, device="cpu"):
        from neslam.nets.depth_completion import DepthCompletionNet
        from neslam.nets.depth_prior import LearnedDepthPrior

        net = DepthCompletionNet.from_pretrained(cfg.weights or None)
        self.net_prior = LearnedDepthPrior(net, device=device, online=cfg.online,
                                           lr=cfg.online_lr)
        self.floor = cfg.floor
        self.fill_holes = cfg.fill_holes
        self.sensor = SensorDepthPrior(cfg.sensor_a, cfg.sensor_b, cfg.sensor_z0, cfg.scale,
                                       cfg.floor)
        self.fallbacks = 0

    def __call__(self, frame):
        frac = self.net_prior.valid_fraction(frame.depth)
        if frac < self.net_prior.min_valid:
            self.fallbacks += 1
            log.info(f"frame {frame.index}: {frac:.2%} of the depth is valid, too sparse for the "
                     "depth completion net: sensor prior instead")
            return self.sensor(frame)
        D, S = self.net_prior(frame)
        D, S = torch.as_tensor(D), torch.as_tensor(S)
        if not self.fill_holes:  # denoise only: the sensor's holes stay holes
            D = torch.where(clean_depth(frame.depth).to(D.device) > 0, D, torch.zeros_like(D))
        # same lower bound on S as the sensor prior, where the net gave a prior at all
        return D, torch.where(D > 0, S.clamp(min=self.floor), S)

    @property
    def online(self) -> bool:
        return self.net_prior.online

    def update(self, frame, uv: torch.Tensor, target: torch.Tensor) -> float | None:
        """One online step: NLL of the net's (D, S) at pixels ``uv (N, 2)`` against the
        rendered map depth ``target (N,)`` (0 = none)."""
        from neslam.nets.depth_completion import gaussian_nll

        u = uv[:, 0].long()
        v = uv[:, 1].long()

        def loss(D, S):
            t = target.to(D)
            return gaussian_nll(D[v, u], S[v, u].clamp(min=self.floor), t)

        return self.net_prior.update(frame, loss)


def prior_from_config(cfg, device="cpu") -> DepthPrior:
    """The prior a :class:`~neslam.slam.config.PriorConfig` names.

    ``"learned"`` is the shipped depth completion network (dense D and a learned S);
    ``"sensor"`` (raw depth + noise model) is the paper's "w/o D_theta" ablation.
    """
    if cfg.kind == "learned":
        return NetworkDepthPrior(cfg, device)
    if cfg.kind == "constant":
        return ConstantDepthPrior(cfg.constant)
    return SensorDepthPrior(cfg.sensor_a, cfg.sensor_b, cfg.sensor_z0, cfg.scale, cfg.floor)


def sample_pixels(
    valid: torch.Tensor, n: int, generator: torch.Generator | None = None, edge: int = 0
) -> torch.Tensor:
    """``n`` pixel coordinates ``(n, 2)`` drawn uniformly (with replacement) from a mask.

    Args:
        valid: ``(H, W)`` bool mask; if it (minus the ``edge`` border) is empty, the whole
            image minus the border is used, so colour-only tracking still gets pixels.
    """
    H, W = valid.shape
    inner = torch.zeros_like(valid)
    inner[edge : H - edge, edge : W - edge] = True
    if not inner.any():
        inner[:] = True
    mask = valid & inner
    if not mask.any():
        mask = inner
    idx = torch.nonzero(mask.reshape(-1), as_tuple=False)[:, 0]
    pick = idx[torch.randint(len(idx), (n,), generator=generator)]
    return torch.stack([(pick % W).float(), (pick // W).float()], dim=-1)


class RandomPixelSelector:
    """Default tracking selector: uniform among valid-depth pixels, own seeded generator."""

    def __init__(self, seed: int = 0, edge: int = 0):
        self.generator = torch.Generator().manual_seed(seed)
        self.edge = edge

    def __call__(self, frame: RGBDFrame, n: int) -> torch.Tensor:
        return self.for_frame(frame)(n)

    def for_frame(self, frame: RGBDFrame):
        """``select(n) -> uv (n, 2)`` for ``frame``, its valid pixels found once: the
        tracker draws pixels on every iteration."""
        valid = clean_depth(frame.depth) > 0
        return lambda n: sample_pixels(valid, n, self.generator, self.edge)
