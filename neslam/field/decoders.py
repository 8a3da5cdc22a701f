"""MLP decoders of the hierarchical field (NICE-SLAM layout, SDF outputs as in NeSLAM).

- coarse / mid: ``(x, feature) -> (s, z)``
- fine: ``(x, mid feature, fine feature) -> (residual s, z)`` with ``s = s_mid + residual``
- colour: ``(x, z0, z1, z2, colour feature) -> rgb``

``z`` is the last hidden activation ``(N, hidden)``: the geometry feature fed to the colour
decoder. SDF heads are squashed to ``[-truncation, truncation]`` with ``t * tanh(raw / t)``,
which is the identity near the surface; occupancy heads return raw logits.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from neslam.field import fused
from neslam.field.config import FieldConfig
from neslam.field.encoding import GaussianFourierFeatures


class SkipMLP(nn.Module):
    """``n_layers`` ReLU layers of width ``hidden``; layer ``skip`` also sees the input again.

    ``kernel="auto"`` runs the layers after the first matmul in the fused C kernel
    (:mod:`neslam.field.fused`) for float32 CPU inputs, except where a second derivative is
    asked for (:func:`~neslam.field.grids.twice_differentiable`); ``"torch"`` always runs
    PyTorch ops, the reference the kernel is tested against.
    """

    def __init__(self, in_dim: int, hidden: int, n_layers: int, skip: int, out_dim: int,
                 kernel: str = "auto"):
        super().__init__()
        self.kernel = kernel
        self.skip = skip if 0 < skip < n_layers else -1
        dims = [in_dim] + [hidden + (in_dim if i == self.skip else 0) for i in range(1, n_layers)]
        self.layers = nn.ModuleList(nn.Linear(d, hidden) for d in dims)
        self.head = nn.Linear(hidden, out_dim)

    def forward(self, inp: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(N, in_dim)`` -> head output ``(N, out_dim)`` and last hidden ``(N, hidden)``."""
        lib = fused.kernels_for(self.kernel, inp, hidden=self.layers[0].weight.shape[0])
        if lib is not None:
            return self._forward_fused(lib, inp)
        first = self.layers[0]
        if self.skip < 0:
            h = torch.relu(first(inp))
        else:
            # the skip layer's input columns multiply in the first layer's matmul: the same
            # sums as concatenating [h, inp] there, without the (N, hidden + in_dim) copy
            w_skip = self.layers[self.skip].weight
            hidden = w_skip.shape[0]
            pre = F.linear(inp, torch.cat([first.weight, w_skip[:, -inp.shape[-1]:]]))
            h = torch.relu(pre[:, :hidden] + first.bias)
            from_inp = pre[:, hidden:]
        for i in range(1, len(self.layers)):
            layer = self.layers[i]
            if i == self.skip:
                h = torch.relu(F.linear(h, layer.weight[:, :hidden], layer.bias) + from_inp)
            else:
                h = torch.relu(layer(h))
        return self.head(h), h

    def _forward_fused(self, lib, inp: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        first = self.layers[0]
        hidden = first.weight.shape[0]
        w = first.weight
        if self.skip > 0:  # the skip layer's input columns ride on the first matmul
            w = torch.cat([w, self.layers[self.skip].weight[:, hidden:]])
        pre = F.linear(inp, w)
        biases = [layer.bias for layer in self.layers]
        hidden_w = [layer.weight[:, :hidden] for layer in self.layers[1:]]
        head = (self.head.weight, self.head.bias)
        if torch.is_grad_enabled() and (pre.requires_grad
                                        or any(p.requires_grad for p in self.parameters())):
            return fused.FusedChain.apply(lib, self.skip, len(biases), pre, *biases,
                                          *hidden_w, *head)
        out, h, _ = fused.chain_forward(lib, pre, self.skip, biases, hidden_w, *head)
        return out, h


class GeometryDecoder(nn.Module):
    """Decodes ``n_inputs`` grid features at ``x`` to an SDF (or occupancy logit) and ``z``."""

    def __init__(self, cfg: FieldConfig, n_inputs: int = 1, seed_offset: int = 0):
        super().__init__()
        self.sdf = cfg.sdf
        self.truncation = float(cfg.truncation)
        self.pe = GaussianFourierFeatures(
            cfg.fourier_features, cfg.fourier_scale, cfg.fourier_seed + seed_offset
        )
        in_dim = self.pe.out_dim + n_inputs * cfg.channels
        self.mlp = SkipMLP(in_dim, cfg.hidden, cfg.n_layers, cfg.skip, 1, cfg.kernel)

    def forward(self, x: torch.Tensor, *features: torch.Tensor):
        """Points ``(N, 3)`` and features ``(N, C)`` each -> ``(N,)`` value, ``(N, hidden)`` z."""
        raw, z = self.mlp(torch.cat([*self.pe.parts(x), *features], dim=-1))
        raw = raw.squeeze(-1)
        if self.sdf:
            t = self.truncation
            raw = t * torch.tanh(raw / t)
        return raw, z


class ColorDecoder(nn.Module):
    """``(x, z0, z1, z2, colour feature)`` -> rgb in [0, 1] ``(N, 3)``."""

    def __init__(self, cfg: FieldConfig):
        super().__init__()
        self.pe = GaussianFourierFeatures(
            cfg.fourier_features, cfg.color_fourier_scale, cfg.fourier_seed + 3
        )
        in_dim = self.pe.out_dim + 3 * cfg.hidden + cfg.grid_channels("color")
        self.mlp = SkipMLP(in_dim, cfg.hidden, cfg.color_layers, cfg.skip, 3, cfg.kernel)

    def forward(self, x, z0, z1, z2, feat) -> torch.Tensor:
        raw, _ = self.mlp(torch.cat([*self.pe.parts(x), z0, z1, z2, feat], dim=-1))
        return torch.sigmoid(raw)


def build_geometry_decoders(cfg: FieldConfig) -> nn.ModuleDict:
    """The three geometry decoders; distinct Fourier seeds keep their encodings independent."""
    return nn.ModuleDict({
        "coarse": GeometryDecoder(cfg, 1, 0),
        "mid": GeometryDecoder(cfg, 1, 1),
        "fine": GeometryDecoder(cfg, 2, 2),
    })
