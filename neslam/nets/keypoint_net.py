"""SuperPoint-style keypoint network: detector heatmap, NMS / top-k, semi-dense descriptors.

Architecture (DeTone et al. 2018, NeSLAM Sec. III-D): a VGG-style encoder maps the grey
image ``(B, 1, H, W)`` to ``(B, C, H/8, W/8)``; the detector head predicts 65 logits per
8x8 cell (64 pixel positions + a "no keypoint" dustbin), a channel softmax drops the dustbin
and depth-to-space turns the cells into an ``H x W`` heatmap; the descriptor head predicts a
coarse ``(B, D, H/8, W/8)`` map that is bilinearly sampled at keypoints and L2-normalised.

Cell channel ``k`` is pixel ``(row, col) = (k // 8, k % 8)`` of its cell, which is exactly
``torch.nn.functional.pixel_shuffle`` ordering.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from neslam.errors import DataError, ShapeError

CELL = 8
WEIGHTS = Path(__file__).resolve().parent.parent / "weights" / "keypoint_net.pt"


@dataclass(frozen=True)
class KeypointNetConfig:
    """Channel widths of the four encoder stages, the heads and the descriptor size.

    SuperPoint uses ``(64, 64, 128, 128)``, head 256, descriptor 256; the default here is a
    CPU-sized version (0.16 M parameters): a 240x320 forward takes about 0.1 s on one
    busy CPU core.
    """

    widths: tuple[int, int, int, int] = (8, 16, 32, 64)
    head: int = 64
    desc_dim: int = 64

    @classmethod
    def scaled(cls, width: float) -> KeypointNetConfig:
        """The default widths times ``width`` (the width knob)."""
        base = cls()
        w = tuple(max(4, int(round(c * width))) for c in base.widths)
        return cls(w, max(8, int(round(base.head * width))), base.desc_dim)


def _block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, padding=1), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
    )


# --- pure ops on heatmaps ------------------------------------------------------------------


def logits_to_heatmap(logits: torch.Tensor) -> torch.Tensor:
    """Cell logits ``(B, 65, Hc, Wc)`` to a keypoint probability heatmap ``(B, 1, 8Hc, 8Wc)``."""
    if logits.dim() != 4 or logits.shape[1] != CELL * CELL + 1:
        raise ShapeError(f"logits must be (B, 65, Hc, Wc), got {tuple(logits.shape)}")
    prob = torch.softmax(logits, dim=1)[:, :-1]
    return F.pixel_shuffle(prob, CELL)


def nms(heatmap: torch.Tensor, radius: int = 4) -> torch.Tensor:
    """Keep only local maxima over a ``(2r+1)^2`` window; other pixels become 0.

    Args:
        heatmap: ``(B, 1, H, W)``.
    """
    if radius <= 0:
        return heatmap
    k = 2 * radius + 1
    # separable (row then column) max: the same square-window max, several times faster
    mx = F.max_pool2d(heatmap, (1, k), stride=1, padding=(0, radius))
    mx = F.max_pool2d(mx, (k, 1), stride=1, padding=(radius, 0))
    return torch.where(heatmap >= mx, heatmap, torch.zeros_like(heatmap))


def topk_keypoints(
    heatmap: torch.Tensor,
    k: int = 300,
    threshold: float = 0.015,
    nms_radius: int = 4,
    border: int = 4,
    mask: torch.Tensor | None = None,
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Keypoints of each image: NMS, border removal, threshold, best ``k`` by score.

    Args:
        heatmap: ``(B, 1, H, W)``.
        mask: optional ``(B, 1, H, W)`` bool of pixels allowed to hold a keypoint.

    Returns:
        per image ``(uv (N, 2) float, scores (N,))``, ``uv = (column, row)``, best first.
    """
    if heatmap.dim() != 4 or heatmap.shape[1] != 1:
        raise ShapeError(f"heatmap must be (B, 1, H, W), got {tuple(heatmap.shape)}")
    h = nms(heatmap, nms_radius)
    B, _, H, W = h.shape
    if border > 0:
        keep = torch.zeros_like(h, dtype=torch.bool)
        keep[..., border:H - border, border:W - border] = True
        h = torch.where(keep, h, torch.zeros_like(h))
    if mask is not None:
        h = torch.where(mask.bool(), h, torch.zeros_like(h))
    out = []
    for b in range(B):
        flat = h[b, 0].flatten()
        idx = torch.nonzero(flat > threshold).squeeze(1)
        scores = flat[idx]
        if k is not None and idx.numel() > k:
            # stable sort so equal scores keep raster order: results are reproducible
            order = torch.sort(scores, descending=True, stable=True).indices[:k]
        else:
            order = torch.sort(scores, descending=True, stable=True).indices
        idx, scores = idx[order], scores[order]
        uv = torch.stack([idx % W, idx // W], dim=1).to(heatmap.dtype)
        out.append((uv, scores))
    return out


def keypoint_map_to_labels(
    kmap: torch.Tensor, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Binary keypoint maps ``(B, H, W)`` to 65-way cell labels ``(B, H/8, W/8)`` long.

    Label 64 is the dustbin (no keypoint in the cell). A cell with several keypoints takes
    one of them; with ``generator`` the choice is random (as in SuperPoint), else the first.
    """
    if kmap.dim() != 3 or kmap.shape[1] % CELL or kmap.shape[2] % CELL:
        raise ShapeError(f"keypoint map must be (B, H, W) with H, W % 8 == 0, got {kmap.shape}")
    cells = F.pixel_unshuffle(kmap[:, None].float(), CELL) * 2.0  # (B, 64, Hc, Wc)
    if generator is not None:
        noise = torch.rand(cells.shape, generator=generator, device=cells.device)
        cells = cells + noise * (cells > 0)
    dust = torch.ones_like(cells[:, :1])
    # index of the first maximum: keypoints (>= 2) beat the dustbin (1)
    return torch.cat([cells, dust], 1).argmax(1)


def labels_to_keypoint_map(labels: torch.Tensor) -> torch.Tensor:
    """65-way cell labels ``(B, Hc, Wc)`` back to a binary keypoint map ``(B, 8Hc, 8Wc)``."""
    one_hot = F.one_hot(labels, CELL * CELL + 1)[..., :-1].permute(0, 3, 1, 2).float()
    return F.pixel_shuffle(one_hot, CELL)[:, 0]


def sample_descriptors(desc: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinearly sample coarse descriptors at pixels and L2-normalise.

    Args:
        desc: ``(D, Hc, Wc)`` descriptor map of one image.
        uv: ``(N, 2)`` pixel coordinates in the full-resolution image.

    Returns:
        ``(N, D)`` unit descriptors.
    """
    D, Hc, Wc = desc.shape
    # cell (i, j) describes the pixel at its centre, 8 j + 3.5
    g = (uv - (CELL - 1) / 2.0) / CELL
    nx = 2 * g[:, 0] / max(Wc - 1, 1) - 1
    ny = 2 * g[:, 1] / max(Hc - 1, 1) - 1
    grid = torch.stack([nx, ny], -1).view(1, 1, -1, 2).to(desc.dtype)
    d = F.grid_sample(desc[None], grid, mode="bilinear", align_corners=True)[0, :, 0]
    return F.normalize(d.t(), dim=1)


def to_gray(color) -> torch.Tensor:
    """RGB ``(H, W, 3)`` numpy/tensor in [0, 1] (or ``(B, 3, H, W)``) to ``(B, 1, H, W)``."""
    from kornia.color import rgb_to_grayscale

    x = torch.as_tensor(np.asarray(color) if not torch.is_tensor(color) else color)
    x = x.float()
    if x.dim() == 2:
        return x[None, None]
    if x.dim() == 3 and x.shape[-1] == 3:
        x = x.permute(2, 0, 1)[None]
    if x.dim() != 4 or x.shape[1] not in (1, 3):
        raise ShapeError(f"image must be (H, W), (H, W, 3) or (B, 1|3, H, W), got {x.shape}")
    return x if x.shape[1] == 1 else rgb_to_grayscale(x)


# --- the network -----------------------------------------------------------------------------


class KeypointNet(nn.Module):
    """SuperPoint-style detector + descriptor. Input grey ``(B, 1, H, W)`` in [0, 1]."""

    def __init__(self, cfg: KeypointNetConfig | None = None):
        super().__init__()
        self.cfg = cfg or KeypointNetConfig()
        c1, c2, c3, c4 = self.cfg.widths
        self.enc1, self.enc2 = _block(1, c1), _block(c1, c2)
        self.enc3, self.enc4 = _block(c2, c3), _block(c3, c4)
        h = self.cfg.head
        self.det = nn.Sequential(
            nn.Conv2d(c4, h, 3, padding=1), nn.BatchNorm2d(h), nn.ReLU(inplace=True),
            nn.Conv2d(h, CELL * CELL + 1, 1),
        )
        self.desc = nn.Sequential(
            nn.Conv2d(c4, h, 3, padding=1), nn.BatchNorm2d(h), nn.ReLU(inplace=True),
            nn.Conv2d(h, self.cfg.desc_dim, 1),
        )

    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        """Returns ``logits (B, 65, Hc, Wc)``, ``heatmap (B, 1, H, W)``, ``desc (B, D, Hc, Wc)``.

        Sizes that are not multiples of 8 are padded (replicate) and the heatmap cropped
        back, so ``Hc = ceil(H / 8)``.
        """
        if image.dim() != 4 or image.shape[1] != 1:
            raise ShapeError(f"image must be (B, 1, H, W) grey, got {tuple(image.shape)}")
        H, W = image.shape[-2:]
        ph, pw = (-H) % CELL, (-W) % CELL
        x = F.pad(image, (0, pw, 0, ph), mode="replicate") if ph or pw else image
        # centre intensities: the statistics the BN layers see stay image-independent
        x = self.enc1(x - 0.5)
        x = self.enc2(F.max_pool2d(x, 2))
        x = self.enc3(F.max_pool2d(x, 2))
        x = self.enc4(F.max_pool2d(x, 2))
        logits = self.det(x)
        desc = F.normalize(self.desc(x), dim=1)
        heat = logits_to_heatmap(logits)[..., :H, :W]
        return {"logits": logits, "heatmap": heat, "desc": desc}

    @torch.no_grad()
    def detect(
        self,
        image,
        k: int = 300,
        threshold: float = 0.015,
        nms_radius: int = 4,
        border: int = 4,
        mask: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """Keypoints of one image (grey ``(H, W)``, RGB ``(H, W, 3)`` or ``(1, 1|3, H, W)``).

        Returns ``uv (N, 2)`` (column, row), ``scores (N,)``, ``desc (N, D)``, ``heatmap (H, W)``.
        """
        was_training = self.training
        self.eval()
        dev = next(self.parameters()).device
        img = to_gray(image).to(dev)
        out = self(img)
        if was_training:
            self.train()
        uv, scores = topk_keypoints(out["heatmap"], k, threshold, nms_radius, border, mask)[0]
        desc = sample_descriptors(out["desc"][0], uv)
        return {"uv": uv, "scores": scores, "desc": desc, "heatmap": out["heatmap"][0, 0]}

    # --- weights ---------------------------------------------------------------------------
    def save(self, path: str | Path, meta: dict | None = None, half: bool = True) -> None:
        """Atomic save of config + state dict (+ free-form ``meta``); ``half`` stores the
        floats as float16 (shipped weights: small files), else as they are."""
        from neslam.io_utils import atomic_torch_save

        state = {k: v.detach().cpu().half() if half and v.is_floating_point() else v.cpu()
                 for k, v in self.state_dict().items()}
        atomic_torch_save({"config": asdict(self.cfg), "state_dict": state,
                           "meta": meta or {}}, path)

    @classmethod
    def load(cls, path: str | Path, device=None) -> KeypointNet:
        path = Path(path)
        if not path.is_file():
            raise DataError("keypoint weights not found", path)
        try:
            blob = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # torch raises many types for a corrupt file
            raise DataError(f"cannot read keypoint weights ({type(e).__name__})", path) from e
        try:
            cfg = blob["config"]
            cfg = KeypointNetConfig(tuple(cfg["widths"]), int(cfg["head"]), int(cfg["desc_dim"]))
            net = cls(cfg)
            net.load_state_dict({k: v.float() if v.is_floating_point() else v
                                 for k, v in blob["state_dict"].items()})
        except (KeyError, RuntimeError, TypeError, ValueError) as e:
            raise DataError(f"not a KeypointNet checkpoint ({e})", path) from e
        net.meta = blob.get("meta", {})
        return net.to(device).eval()

    @classmethod
    def from_pretrained(cls, path: str | Path | None = None, device=None) -> KeypointNet:
        """The weights shipped in ``neslam/weights/keypoint_net.pt`` (no download)."""
        return cls.load(WEIGHTS if path is None else path, device)


def keypoint_pixel_selector(
    net: KeypointNet,
    threshold: float = 0.005,
    nms_radius: int = 3,
    border: int = 4,
    seed: int = 0,
) -> Callable:
    """A SLAM ``pixel_selector(frame, n) -> (n, 2) uv`` that returns detected keypoints.

    Keypoints on missing depth are skipped; when fewer than ``n`` remain, the rest are
    random valid-depth pixels (seeded), so a textureless frame still gets ``n`` pixels.
    The attribute ``last_n_keypoints`` of the returned callable says how many were real.
    """
    gen = torch.Generator().manual_seed(seed)

    def select(frame, n: int) -> torch.Tensor:
        depth = torch.as_tensor(frame.depth)
        dev = next(net.parameters()).device
        mask = (depth > 0)[None, None].to(dev)
        kp = net.detect(frame.color, k=n, threshold=threshold, nms_radius=nms_radius,
                        border=border, mask=mask)["uv"].cpu()
        select.last_n_keypoints = int(kp.shape[0])
        if kp.shape[0] >= n:
            return kp[:n]
        valid = torch.nonzero(depth.flatten() > 0).squeeze(1)
        if valid.numel() == 0:
            valid = torch.arange(depth.numel())
        pick = valid[torch.randint(valid.numel(), (n - kp.shape[0],), generator=gen)]
        W = depth.shape[1]
        extra = torch.stack([pick % W, pick // W], 1).float()
        return torch.cat([kp, extra], 0)

    select.last_n_keypoints = 0
    return select
