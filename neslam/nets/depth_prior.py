"""The learned depth prior: an RGB-D frame -> dense depth D and its standard deviation S.

Fits the SLAM core's ``depth_prior`` hook (``Callable[[RGBDFrame], (D, S)]``). Defined
behaviour on bad input (no exception, never NaN):

* non-finite or negative depth readings are treated as missing; non-finite colour -> 0;
* fewer than ``min_valid`` measured pixels (e.g. an all-zero depth map): the fallback is
  "no prior", D = 0 and S = 0 everywhere (what the raw-depth prior gives for missing
  pixels), because a depth scale cannot be inferred from colour alone;
* colour and depth of different sizes (only possible through :meth:`predict`, a frame checks
  itself) raise :class:`~neslam.errors.ShapeError`.
"""

from __future__ import annotations

import copy
import warnings
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import torch

from neslam.errors import ShapeError
from neslam.io_utils import atomic_write_bytes
from neslam.nets.depth_completion import DepthCompletionNet, gaussian_nll
from neslam.viz import colorize as _colorize
from neslam.viz import encode_png


class LearnedDepthPrior:
    """``prior(frame) -> (D, S)`` ``(H, W)`` float32 metres from :class:`DepthCompletionNet`.

    Args:
        net: the network; default :meth:`DepthCompletionNet.from_pretrained`. It is copied
            when ``online`` is on, so online updates never touch the caller's network.
        device: torch device to run on.
        output: ``"numpy"`` (default) or ``"torch"`` (CPU float32 tensors).
        min_valid: fraction of measured pixels below which the "no prior" fallback applies.
        online: enable :meth:`update` (the paper's incremental update during mapping).
        lr: learning rate of the online Adam step.
    """

    def __init__(self, net: DepthCompletionNet | None = None, device="cpu",
                 output: str = "numpy", min_valid: float = 0.01, online: bool = False,
                 lr: float = 1e-5):
        if output not in ("numpy", "torch"):
            raise ShapeError(f"output must be 'numpy' or 'torch', got {output!r}")
        net = net if net is not None else DepthCompletionNet.from_pretrained()
        self.net = (copy.deepcopy(net) if online else net).to(device).eval()
        self.device = torch.device(device)
        self.output, self.min_valid, self.online = output, min_valid, online
        self._opt = torch.optim.Adam(self.net.parameters(), lr=lr) if online else None
        self.n_updates = 0

    def __call__(self, frame) -> tuple:
        return self.predict(frame.color, frame.depth)

    def _inputs(self, color, depth) -> tuple[torch.Tensor, torch.Tensor]:
        color = np.asarray(color, dtype=np.float32)
        depth = np.asarray(depth, dtype=np.float32)
        if color.ndim != 3 or color.shape[2] != 3 or depth.ndim != 2:
            raise ShapeError(f"need color (H, W, 3) and depth (H, W), got {color.shape} and "
                             f"{depth.shape}")
        if color.shape[:2] != depth.shape:
            raise ShapeError(f"color {color.shape[:2]} and depth {depth.shape} differ in size; "
                             "resize the depth (nearest) to the colour first")
        rgb = torch.from_numpy(np.ascontiguousarray(color)).permute(2, 0, 1)[None]
        d = torch.from_numpy(np.ascontiguousarray(depth))[None, None]
        return rgb.to(self.device), d.to(self.device)

    @staticmethod
    def valid_fraction(depth) -> float:
        """Share of the pixels of ``depth`` (array or tensor, 0 / non-finite = missing) with
        a reading: below ``min_valid`` there is no learned prior."""
        d = torch.as_tensor(depth)
        return float((torch.isfinite(d) & (d > 0)).float().mean())

    def _has_enough_depth(self, d: torch.Tensor) -> bool:
        frac = self.valid_fraction(d)
        if frac < self.min_valid:
            warnings.warn(f"only {frac:.2%} of the depth is valid: no learned prior for this "
                          "frame (D = S = 0)", RuntimeWarning, stacklevel=3)
            return False
        return True

    def predict(self, color, depth) -> tuple:
        """``color (H, W, 3)`` [0, 1], ``depth (H, W)`` metres (0 = missing) -> ``(D, S)``."""
        rgb, d = self._inputs(color, depth)
        if not self._has_enough_depth(d):
            D = S = torch.zeros(d.shape[-2:])
        else:
            with torch.no_grad():
                out = self.net(rgb, d)
            D, S = _finite(out["depth"][0, 0]), _finite(out["std"][0, 0])
        return self._wrap(D, S)

    def _wrap(self, D: torch.Tensor, S: torch.Tensor) -> tuple:
        D, S = D.detach().float().cpu(), S.detach().float().cpu()
        if self.output == "torch":
            return D, S
        return D.numpy(), S.numpy()

    def update(self, frame, loss: Callable | np.ndarray | torch.Tensor) -> float | None:
        """One online optimiser step on ``frame``; returns the loss, or None if not run.

        ``loss`` is either a callable ``(D, S) -> scalar`` on the ``(H, W)`` tensors with
        gradient (e.g. the mapping depth loss against the rendered map depth), or a target
        depth ``(H, W)`` (rendered from the map, 0 = none) for the Gaussian NLL. Skipped
        (None) when ``online`` is off, the frame has too little depth, or the loss is not
        finite (the step is dropped rather than corrupt the weights).
        """
        if not self.online:
            return None
        rgb, d = self._inputs(frame.color, frame.depth)
        if not self._has_enough_depth(d):
            return None
        # BN statistics stay frozen: one frame is too small a batch to estimate them
        self.net.eval()
        out = self.net(rgb, d)
        D, S = out["depth"][0, 0], out["std"][0, 0]
        if callable(loss):
            value = loss(D, S)
        else:
            target = torch.as_tensor(np.asarray(loss, dtype=np.float32), device=self.device)
            if target.shape != D.shape:
                raise ShapeError(f"target depth {tuple(target.shape)} != {tuple(D.shape)}")
            value = gaussian_nll(D, S, target)
        if not bool(torch.isfinite(value.detach())):
            return None
        self._opt.zero_grad(set_to_none=True)
        value.backward()
        self._opt.step()
        self.n_updates += 1
        return value.item()


def _finite(x: torch.Tensor) -> torch.Tensor:
    return torch.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)


def colorize(x: np.ndarray, vmin: float | None = None, vmax: float | None = None,
             colormap: int | None = None) -> np.ndarray:
    """``(H, W)`` values -> ``(H, W, 3)`` uint8 BGR colour map; 0 / non-finite are black."""
    x = np.asarray(x, dtype=np.float32)
    ok = np.isfinite(x) & (x > 0)
    if not ok.any():
        return np.zeros((*x.shape, 3), np.uint8)
    lo = float(np.percentile(x[ok], 1)) if vmin is None else vmin
    hi = float(np.percentile(x[ok], 99)) if vmax is None else vmax
    return _colorize(np.where(ok, x, lo), lo, hi, ok,
                     cv2.COLORMAP_TURBO if colormap is None else colormap)


def write_prior_images(out_dir, index: int, D: np.ndarray, S: np.ndarray,
                       max_depth: float | None = None, depth16: bool = False) -> tuple:
    """Write ``out_dir/{index:06d}_depth.png`` and ``_std.png`` (colour-mapped, atomically);
    with ``depth16`` also ``_depth16.png``, D as 16-bit TUM scale (value / 5000 = metres)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, img in (("depth", colorize(D, 0.0 if max_depth else None, max_depth)),
                      ("std", colorize(S))):
        p = out_dir / f"{index:06d}_{name}.png"
        atomic_write_bytes(p, encode_png(img))
        paths.append(p)
    if depth16:
        from neslam.data.io import write_depth
        from neslam.data.tum import TUM_DEPTH_SCALE

        p = out_dir / f"{index:06d}_depth16.png"
        write_depth(p, D, TUM_DEPTH_SCALE)
        paths.append(p)
    return tuple(paths)
