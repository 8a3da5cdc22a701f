"""Depth completion and denoising network D_theta (NeSLAM Sec. III-B).

``D_theta(I, D) = (D_ini, omega, gamma, S)``: a ResNet-style UNet encoder/decoder with
mirror connections into "Up-Projection-Cat" layers and an ACSPF context module, two heads
(initial depth, standard deviation) plus a guidance head (non-local affinities ``omega``
with offsets, confidence ``gamma``, anchor weights), and NLSPN refinement of depth and S.

Shapes: ``rgb (B, 3, H, W)`` in [0, 1], ``depth (B, 1, H, W)`` metres with 0 = missing;
any ``H, W`` (inputs are padded to a multiple of 16 and the outputs cropped back).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from scipy import ndimage
from torch import nn

from neslam.errors import ConfigError, DataError, ShapeError
from neslam.nets.acspf import ACSPF, conv_bn_relu
from neslam.nets.nlspn import NLSPN

WEIGHTS = Path(__file__).resolve().parents[1] / "weights" / "depth_completion.pt"
STRIDE = 16

# encoder widths at 1/2, 1/4, 1/8, 1/16; decoder widths of its six layers
WIDTHS = {
    "small": ((16, 32, 64, 128), (64, 64, 32, 32, 16, 16)),
    "paper": ((64, 256, 512, 1024), (512, 512, 256, 256, 64, 64)),
}


@dataclass
class DepthNetConfig:
    """Architecture of :class:`DepthCompletionNet` (stored in the weight file)."""

    width: str = "small"  # key of WIDTHS
    max_depth: float = 10.0  # metres; depths are divided by it before entering the net
    s_floor: float = 0.002  # metres; S never goes below it
    neighbours: int = 8
    iterations: int = 6
    dilation: int = 1
    blocks: int = 1  # residual blocks per encoder level
    std_scale: float = 1.0  # post-hoc calibration of the final S, fitted on held-out scenes
    base_fill: str = "pyramid"  # the classical hole fill the depth head corrects: key of BASE_FILLS

    def __post_init__(self) -> None:
        if self.width not in WIDTHS:
            raise ConfigError("width", f"must be one of {sorted(WIDTHS)}, got {self.width!r}")
        if not self.max_depth > 0:
            raise ConfigError("max_depth", f"must be > 0, got {self.max_depth}")
        if not self.s_floor > 0:
            raise ConfigError("s_floor", f"must be > 0, got {self.s_floor}")
        if self.iterations < 0:
            raise ConfigError("iterations", f"must be >= 0, got {self.iterations}")
        if not self.std_scale > 0:
            raise ConfigError("std_scale", f"must be > 0, got {self.std_scale}")
        if self.base_fill not in BASE_FILLS:
            raise ConfigError("base_fill",
                              f"must be one of {sorted(BASE_FILLS)}, got {self.base_fill!r}")

    @classmethod
    def from_dict(cls, d: dict) -> DepthNetConfig:
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})


class ResBlock(nn.Module):
    """ResNet basic block ``(B, cin, H, W) -> (B, cout, H/s, W/s)``."""

    def __init__(self, cin: int, cout: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.skip = None
        if stride != 1 or cin != cout:
            self.skip = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False),
                                      nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.bn2(self.conv2(F.relu(self.bn1(self.conv1(x)))))
        return F.relu(y + (x if self.skip is None else self.skip(x)))


class UpProjCat(nn.Module):
    """Bilinear up-sampling, concatenation of the mirror feature, conv + BN + ReLU."""

    def __init__(self, cin: int, cskip: int, cout: int):
        super().__init__()
        self.conv = conv_bn_relu(cin + cskip, cout)

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        x = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=False)
        return self.conv(torch.cat([x, skip], dim=1))


def masked_pyramid_fill(depth: torch.Tensor, levels: int | None = None) -> torch.Tensor:
    """Classical push-pull hole filling ``(B, 1, H, W) -> (B, 1, H, W)``.

    Valid pixels keep their value; a hole takes the masked mean of the finest pyramid level
    that has data around it. It gives the network a dense starting point so its heads only
    learn corrections. Images with no valid pixel stay 0.
    """
    valid = (depth > 0).to(depth.dtype)
    num, den = depth * valid, valid
    if levels is None:
        levels = max(int(torch.tensor(max(depth.shape[-2:])).log2().ceil()), 1)
    pyr = [(num, den)]
    for _ in range(levels):
        num = F.avg_pool2d(num, 2, ceil_mode=True)
        den = F.avg_pool2d(den, 2, ceil_mode=True)
        pyr.append((num, den))
    fill = num / den.clamp_min(1e-8)
    for num, den in reversed(pyr[:-1]):
        up = F.interpolate(fill, size=num.shape[-2:], mode="bilinear", align_corners=False)
        fill = torch.where(den > 0, num / den.clamp_min(1e-8), up)
    return fill


def nearest_fill_np(depth: np.ndarray) -> np.ndarray:
    """Nearest-valid-pixel fill ``(H, W) -> (H, W)``: each hole (``<= 0``) takes the value of
    the valid pixel nearest to it (Euclidean). An image with no valid pixel is returned as is.
    """
    valid = depth > 0
    if valid.all() or not valid.any():
        return depth.copy()
    _, (iy, ix) = ndimage.distance_transform_edt(~valid, return_indices=True)
    return depth[iy, ix]


def inpaint_fill_np(depth: np.ndarray, method: int | None = None, radius: int = 5) -> np.ndarray:
    """``cv2.inpaint`` of the holes (``<= 0``) of ``(H, W)`` metres (default Telea's method),
    on 16-bit depth in 0.2 mm steps: on float32 Telea overshoots below 0."""
    import cv2

    method = cv2.INPAINT_TELEA if method is None else method
    u16 = np.clip(np.round(depth * 5000), 0, 65535).astype(np.uint16)
    out = cv2.inpaint(u16, (depth <= 0).astype(np.uint8), radius, method)
    return out.astype(np.float32) / 5000


def _per_image(fill_np):
    """A ``(H, W)`` numpy fill as a ``(B, 1, H, W)`` tensor op (computed on the CPU, returned
    on the input's device; the input is data, so no gradient flows)."""
    def fill(depth: torch.Tensor) -> torch.Tensor:
        d = depth.detach().cpu().float().numpy()
        out = np.stack([fill_np(d[b, 0])[None] for b in range(d.shape[0])])
        return torch.from_numpy(out).to(depth)
    return fill


nearest_fill = _per_image(nearest_fill_np)
inpaint_fill = _per_image(inpaint_fill_np)

# Unlike the pyramid's averages, nearest and Telea never blend the two sides of a depth edge
# far into a hole, which is where most sensor holes lie
BASE_FILLS = {"pyramid": masked_pyramid_fill, "nearest": nearest_fill, "telea": inpaint_fill}


def gaussian_nll(
    depth: torch.Tensor, std: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """Paper Eq. (2): mean of ``log S^2 + (D - D_gt)^2 / S^2`` over valid target pixels.

    Valid: ``target > 0`` and finite (and ``mask`` if given). Returns a zero that still
    carries the graph when no pixel is valid.
    """
    valid = torch.isfinite(target) & (target > 0)
    if mask is not None:
        valid &= mask.to(torch.bool)
    var = std.pow(2)
    t = torch.where(valid, target, depth.detach())
    nll = torch.log(var) + (depth - t).pow(2) / var
    n = valid.sum()
    if n == 0:
        return (nll * 0).sum()
    return (nll * valid).sum() / n


class DepthCompletionNet(nn.Module):
    """RGB + sparse/noisy depth -> dense depth ``D`` and standard deviation ``S`` (metres)."""

    def __init__(self, cfg: DepthNetConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or DepthNetConfig()
        enc, dec = WIDTHS[cfg.width]
        # Full-resolution convolutions dominate the CPU cost, so the net works at 1/2
        # resolution on pixel-unshuffled input and pixel-shuffles its heads back: every
        # input pixel still reaches the heads, at a quarter of the spatial work.
        # input channels: rgb (3), depth/max (1), valid mask (1), filled depth/max (1)
        self.stem = conv_bn_relu(4 * 6, dec[5])
        levels, cin = [], dec[5]
        for i, c in enumerate(enc):
            blocks = [ResBlock(cin, c, stride=1 if i == 0 else 2)]
            blocks += [ResBlock(c, c) for _ in range(cfg.blocks - 1)]
            levels.append(nn.Sequential(*blocks))
            cin = c
        self.encoder = nn.ModuleList(levels)  # at 1/2, 1/4, 1/8, 1/16
        self.context = ACSPF(enc[3])
        self.up1 = UpProjCat(enc[3], enc[2], dec[0])  # -> 1/8
        self.dec1 = conv_bn_relu(dec[0], dec[1])
        self.up2 = UpProjCat(dec[1], enc[1], dec[2])  # -> 1/4
        self.dec2 = conv_bn_relu(dec[2], dec[3])
        self.up3 = UpProjCat(dec[3], enc[0], dec[4])  # -> 1/2
        self.up4 = UpProjCat(dec[4], dec[5], dec[5])  # 1/2, mirror of the stem
        ch = dec[5] + 4 * 3  # decoder features + the (unshuffled) depth channels again
        K = cfg.neighbours
        self.depth_head = nn.Sequential(conv_bn_relu(ch, ch), nn.Conv2d(ch, 4, 3, padding=1))
        self.std_head = nn.Sequential(conv_bn_relu(ch, ch), nn.Conv2d(ch, 4, 3, padding=1))
        # guidance: K+1 affinity logits, 2K offset residuals, gamma, anchor weight
        self.guide_head = nn.Sequential(conv_bn_relu(ch, ch),
                                        nn.Conv2d(ch, 4 * (3 * K + 3), 3, padding=1))
        self.nlspn = NLSPN(K, cfg.iterations, cfg.dilation)
        self._init_heads()

    def _init_heads(self) -> None:
        # start as "filled input, regular 3x3 ring, moderate S": training moves from there
        for head in (self.depth_head, self.std_head, self.guide_head):
            nn.init.zeros_(head[-1].weight)
            nn.init.zeros_(head[-1].bias)
        with torch.no_grad():
            self.std_head[-1].bias.fill_(-3.0)

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor) -> dict[str, torch.Tensor]:
        """Returns ``depth, std`` (refined) and ``depth_init, std_init, confidence,
        anchor_weight`` ``(B, 1, H, W)``, ``affinity (B, K+1, H, W)``, ``offsets (B, 2K, H, W)``.
        """
        rgb, depth = _check_inputs(rgb, depth)
        H, W = depth.shape[-2:]
        ph, pw = (-H) % STRIDE, (-W) % STRIDE
        if ph or pw:
            rgb = F.pad(rgb, (0, pw, 0, ph), mode="replicate")
            depth = F.pad(depth, (0, pw, 0, ph))  # padded pixels are "missing"
        out = self._forward_padded(rgb, depth)
        return {k: v[..., :H, :W] for k, v in out.items()}

    def _forward_padded(self, rgb, depth):
        cfg, K = self.cfg, self.cfg.neighbours
        valid = (depth > 0).to(depth.dtype)
        filled = BASE_FILLS[cfg.base_fill](depth) / cfg.max_depth
        d_n = depth / cfg.max_depth
        dch = torch.cat([d_n, valid, filled], dim=1)
        x = F.pixel_unshuffle(torch.cat([(rgb - 0.5) / 0.25, dch], dim=1), 2)
        s0 = self.stem(x)
        feats, f = [], s0
        for level in self.encoder:
            f = level(f)
            feats.append(f)
        f = self.context(feats[3])
        f = self.dec1(self.up1(f, feats[2]))
        f = self.dec2(self.up2(f, feats[1]))
        f = self.up3(f, feats[0])
        f = self.up4(f, s0)
        f = torch.cat([f, F.pixel_unshuffle(dch, 2)], dim=1)

        def head(h):
            return F.pixel_shuffle(h(f), 2)

        d_ini = (filled + 0.1 * head(self.depth_head)).clamp_min(1e-4) * cfg.max_depth
        s_ini = cfg.s_floor + 0.1 * cfg.max_depth * F.softplus(head(self.std_head))
        g = head(self.guide_head)
        logits, off = g[:, : K + 1], g[:, K + 1: 3 * K + 1]
        conf = torch.sigmoid(g[:, 3 * K + 1: 3 * K + 2])
        anchor_w = torch.sigmoid(g[:, 3 * K + 2:] - 2.0)
        d, s = self.nlspn(d_ini, s_ini, logits, off, conf, measured=depth, anchor_weight=anchor_w)
        s = (s * cfg.std_scale).clamp_min(cfg.s_floor)
        return {"depth": d, "std": s, "depth_init": d_ini,
                "std_init": s_ini, "confidence": conf, "anchor_weight": anchor_w * valid,
                "affinity": logits, "offsets": off}

    @classmethod
    def from_pretrained(cls, path: str | Path | None = None, map_location="cpu"):
        """The shipped network (``neslam/weights/depth_completion.pt``), in eval mode."""
        path = Path(path) if path is not None else WEIGHTS
        if not path.is_file():
            raise DataError("weight file not found (train it with `neslam train depth`)", path)
        try:
            ckpt = torch.load(path, map_location=map_location, weights_only=True)
            net = cls(DepthNetConfig.from_dict(ckpt["config"]))
            state = {k: v.float() if v.is_floating_point() else v
                     for k, v in ckpt["state_dict"].items()}
            net.load_state_dict(state)
        except Exception as e:  # torch.load raises many types (pickle, zip, key errors)
            raise DataError(f"not a valid depth-completion weight file ({e})", path) from None
        net.meta = ckpt.get("meta", {})
        return net.eval()

    def checkpoint(self, meta: dict | None = None, half: bool = True) -> dict:
        """Serializable dict; ``half`` stores float weights as float16 (halves the file)."""
        state = {k: v.detach().cpu().half() if half and v.is_floating_point() else v.cpu()
                 for k, v in self.state_dict().items()}
        return {"config": asdict(self.cfg), "state_dict": state, "meta": meta or {}}


def _check_inputs(rgb: torch.Tensor, depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Shape checks; non-finite or negative depth -> missing, non-finite colour -> 0."""
    if rgb.dim() != 4 or rgb.shape[1] != 3:
        raise ShapeError(f"rgb must be (B, 3, H, W), got {tuple(rgb.shape)}")
    if depth.dim() != 4 or depth.shape[1] != 1:
        raise ShapeError(f"depth must be (B, 1, H, W), got {tuple(depth.shape)}")
    if rgb.shape[0] != depth.shape[0] or rgb.shape[-2:] != depth.shape[-2:]:
        raise ShapeError(f"rgb {tuple(rgb.shape)} and depth {tuple(depth.shape)} do not match")
    depth = torch.where(torch.isfinite(depth) & (depth > 0), depth, torch.zeros_like(depth))
    rgb = torch.nan_to_num(rgb, nan=0.0, posinf=1.0, neginf=0.0).clamp(0.0, 1.0)
    return rgb, depth
