"""The hierarchical neural field: coarse / mid / fine geometry grids and a colour grid.

Geometry decoders are pretrained (:mod:`neslam.field.pretrain`) and frozen during SLAM; only
the grids, the colour decoder and ``beta`` are optimised online.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import torch
from torch import nn

from neslam.errors import ConfigError, DataError, ShapeError
from neslam.field.config import STAGES, FieldConfig
from neslam.field.decoders import ColorDecoder, build_geometry_decoders
from neslam.field.density import effective_beta
from neslam.field.grids import FeatureGrid
from neslam.field.hashgrid import HashGrid

WEIGHTS_PATH = Path(__file__).resolve().parents[1] / "weights" / "geometry_decoders.pt"
QUERY_STAGES = ("mid", "fine", "color")


def default_weights_path(cfg: FieldConfig) -> Path:
    """Shipped decoder file of the SDF field, or of the occupancy ("w/o SDF") variant."""
    if cfg.sdf:
        return WEIGHTS_PATH
    return WEIGHTS_PATH.with_name("geometry_decoders_occupancy.pt")


def snap_bounds(bounds: torch.Tensor, step: float) -> torch.Tensor:
    """Grow an AABB ``(2, 3)`` outwards to multiples of ``step``."""
    lo = torch.floor(bounds[0] / step + 1e-6) * step
    hi = torch.ceil(bounds[1] / step - 1e-6) * step
    hi = torch.maximum(hi, lo + step)
    return torch.stack([lo, hi])


def points_aabb(points: torch.Tensor, margin: float) -> torch.Tensor:
    """AABB ``(2, 3)`` of the finite rows of ``points`` ``(N, 3)``, grown by ``margin``."""
    if points.dim() != 2 or points.shape[-1] != 3:
        raise ShapeError(f"points must be (N, 3), got {tuple(points.shape)}")
    p = points.detach()
    p = p[torch.isfinite(p).all(dim=-1)]
    if p.shape[0] == 0:
        raise ShapeError("no finite points to bound the scene (empty or all-invalid depth?)")
    return torch.stack([p.min(0).values - margin, p.max(0).values + margin])


class NeuralField(nn.Module):
    """Scene field over the world AABB ``bounds`` ``(2, 3)`` (metres, snapped to coarse voxels)."""

    def __init__(self, cfg: FieldConfig | None = None, bounds=None):
        super().__init__()
        self.cfg = cfg = cfg if cfg is not None else FieldConfig()
        if bounds is None:
            raise ShapeError("NeuralField needs bounds (2, 3); use NeuralField.from_points")
        b = torch.as_tensor(bounds, dtype=torch.float32).detach().cpu()
        self._check_bounds(b)
        b = snap_bounds(b, cfg.bounds_step)
        self.register_buffer("_bounds", b)
        self._gen = torch.Generator().manual_seed(cfg.seed)
        self.grids = nn.ModuleDict({
            lvl: FeatureGrid(cfg.voxel(lvl), cfg.grid_channels(lvl), self._grid_bounds(lvl, b),
                             cfg.grid_init_std, self._gen, cfg.kernel)
            for lvl in STAGES if lvl != "color" or cfg.color_encoding == "grid"
        })
        if cfg.color_encoding == "hash":
            self.grids["color"] = HashGrid(cfg.hash_levels, cfg.hash_features,
                                           cfg.hash_log2_table, cfg.hash_coarsest,
                                           cfg.hash_finest, generator=self._gen,
                                           kernel=cfg.kernel)
        if cfg.detail_levels > 0:
            # zero-initialised: the residual starts at 0 and only grows where a loss asks
            self.grids["detail"] = HashGrid(cfg.detail_levels, cfg.detail_features,
                                            cfg.detail_log2_table, cfg.detail_coarsest,
                                            cfg.detail_finest, init_std=0.0,
                                            generator=self._gen, kernel=cfg.kernel)
        self.decoders = build_geometry_decoders(cfg)
        self.color_decoder = ColorDecoder(cfg)
        # Unconstrained; the density uses |beta| + beta_min (see effective_beta).
        self.beta = nn.Parameter(torch.tensor(cfg.beta_init - cfg.beta_min))

    # --- construction ----------------------------------------------------------------------
    @classmethod
    def from_points(
        cls,
        points: torch.Tensor,
        cfg: FieldConfig | None = None,
        margin: float | None = None,
        pretrained: bool = True,
    ) -> NeuralField:
        """Field whose bounds enclose ``points`` ``(N, 3)`` (e.g. first-frame depth) + margin."""
        cfg = cfg if cfg is not None else FieldConfig()
        m = cfg.margin if margin is None else float(margin)
        field = cls(cfg, points_aabb(points, m))
        if pretrained:
            field.load_pretrained_decoders()
        return field.to(points.device)

    def _check_bounds(self, b: torch.Tensor) -> None:
        if b.shape != (2, 3):
            raise ShapeError(f"bounds must be (2, 3), got {tuple(b.shape)}")
        if not torch.isfinite(b).all():
            raise ShapeError(f"bounds must be finite, got {b.tolist()}")
        ext = b[1] - b[0]
        if (ext <= 0).any():
            raise ShapeError(f"bounds must have min < max on every axis, got {b.tolist()}")
        if (ext > self.cfg.max_extent).any():
            raise ShapeError(
                f"scene extent {ext.tolist()} m exceeds FieldConfig.max_extent="
                f"{self.cfg.max_extent} m (outlier depth or a diverged pose?)"
            )

    def _grid_bounds(self, level: str, b: torch.Tensor) -> torch.Tensor:
        # the coarse grid spans whole coarse voxels; the finer ones only the bounds (snapped
        # to cfg.bounds_step), which is 2-3x less memory and optimiser work per step
        return snap_bounds(b, self.cfg.voxel_coarse) if level == "coarse" else b

    @property
    def bounds(self) -> torch.Tensor:
        """World AABB ``(2, 3)`` (multiples of ``cfg.bounds_step``); outside is empty space."""
        return self._bounds

    def effective_beta(self) -> torch.Tensor:
        return effective_beta(self.beta, self.cfg.beta_min)

    @torch.no_grad()
    def ensure_bounds(self, points: torch.Tensor, margin: float | None = None) -> bool:
        """Grow the bounds to cover ``points`` ``(N, 3)`` + margin, keeping existing features.

        Returns True when the grids were reallocated: their ``nn.Parameter`` objects changed, so
        any optimiser holding them must be rebuilt.
        """
        m = self.cfg.margin if margin is None else float(margin)
        try:
            need = points_aabb(points, m).to(self._bounds)
        except ShapeError:
            return False
        lo = torch.minimum(self._bounds[0], need[0])
        hi = torch.maximum(self._bounds[1], need[1])
        if torch.equal(lo, self._bounds[0]) and torch.equal(hi, self._bounds[1]):
            return False
        new = snap_bounds(torch.stack([lo, hi]).cpu(), self.cfg.bounds_step)
        self._check_bounds(new)
        changed = False
        for lvl, grid in self.grids.items():
            changed |= grid.reallocate(self._grid_bounds(lvl, new), self._gen)
        self._bounds = new.to(self._bounds.device)
        return changed

    # --- parameters ------------------------------------------------------------------------
    def grid_parameters(self, stage: str) -> list[nn.Parameter]:
        """Grids optimised in a mapping stage.

        ``coarse``: coarse; ``mid``: mid; ``fine``: mid + fine (+ detail); ``color``: all grids.
        """
        levels = {"coarse": ("coarse",), "mid": ("mid",), "fine": ("mid", "fine", "detail"),
                  "color": (*STAGES, "detail")}
        if stage not in levels:
            raise ConfigError("stage", f"unknown stage {stage!r}, expected one of {list(levels)}")
        return [self.grids[lvl].feat for lvl in levels[stage] if lvl in self.grids]

    def set_trainable(self, stage: str | None, color_decoder: bool = False) -> None:
        """Let autograd touch only the grids of ``stage`` (None: no grid, e.g. tracking).

        Gradients of frozen grids are then never computed, which roughly halves the backward
        pass of the early stages on CPU; geometry decoders stay frozen either way.
        """
        train = set() if stage is None else {id(p) for p in self.grid_parameters(stage)}
        for grid in self.grids.values():
            grid.feat.requires_grad_(id(grid.feat) in train)
        for p in self.color_decoder.parameters():
            p.requires_grad_(color_decoder)

    @contextlib.contextmanager
    def frozen(self):
        """Inside the block no parameter requires grad, so a backward pass to the query
        points (tracking's pose) computes no map gradient; the flags are restored after."""
        params = list(self.parameters())
        before = [p.requires_grad for p in params]
        for p in params:
            p.requires_grad_(False)
        try:
            yield self
        finally:
            for p, flag in zip(params, before):
                p.requires_grad_(flag)

    def color_decoder_parameters(self) -> list[nn.Parameter]:
        return list(self.color_decoder.parameters())

    def geometry_decoder_parameters(self) -> list[nn.Parameter]:
        return list(self.decoders.parameters())

    def load_pretrained_decoders(self, path: str | Path | None = None, freeze: bool = True):
        """Load the shipped geometry decoders (``neslam/weights/geometry_decoders.pt``)."""
        path = Path(path) if path is not None else default_weights_path(self.cfg)
        if not path.is_file():
            raise DataError("pretrained geometry decoders not found (run `neslam train "
                            "decoders`)", path)
        try:
            blob = torch.load(path, map_location="cpu", weights_only=True)
            signature, state = blob["signature"], blob["state_dict"]
        except Exception as e:  # any unreadable file is the same user error
            raise DataError(f"cannot read decoder weights: {e}", path) from e
        mine = self.cfg.decoder_signature()
        for key, value in mine.items():
            if signature.get(key) != value:
                raise ConfigError(key, f"is {value!r} but {path.name} was trained with "
                                       f"{signature.get(key)!r}")
        self.decoders.load_state_dict(state)
        for p in self.decoders.parameters():
            p.requires_grad_(not freeze)
        return blob.get("meta", {})

    # --- queries ---------------------------------------------------------------------------
    def init_free_space(self, steps: int = 200, n: int = 2048) -> dict[str, float]:
        """Fill the geometry grids with the features the (frozen) decoders read as free space.

        With zero features the pretrained decoders output a faint uniform SDF (~2 cm), which
        VolSDF renders as fog filling every unobserved ray. This finds one feature vector
        per level (coarse/mid SDF ~ 0.9 truncation, fine residual ~ 0; below saturation of
        the tanh head, so mapping can still carve surfaces) and adds it to every vertex:
        unobserved space then renders empty and mapping only has to carve the surfaces.
        Returns the mean decoded SDF per level afterwards.
        """
        if not self.cfg.sdf:
            return {}
        d, C = self.decoders, self.cfg.channels
        dev = self._bounds.device
        target = 0.9 * self.cfg.truncation
        z = {k: torch.zeros(C, device=dev, requires_grad=True) for k in ("coarse", "mid", "fine")}
        opt = torch.optim.Adam(list(z.values()), lr=0.01)
        gen = torch.Generator().manual_seed(self.cfg.seed + 7)
        lo, hi = self._bounds[0], self._bounds[1]
        for _ in range(steps):
            x = lo + torch.rand(n, 3, generator=gen).to(dev) * (hi - lo)
            zc, zm, zf = (z[k].expand(n, C) for k in ("coarse", "mid", "fine"))
            s_c, _ = d["coarse"](x, zc)
            s_m, _ = d["mid"](x, zm)
            r, _ = d["fine"](x, zm, zf)
            loss = (s_c - target).abs().mean() + (s_m - target).abs().mean() + r.abs().mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        for p in d.parameters():  # decoders trained online must not keep these gradients
            p.grad = None
        for k, v in z.items():
            self.grids[k].set_fill(v.detach())
        with torch.no_grad():
            x = lo + torch.rand(n, 3, generator=gen).to(dev) * (hi - lo)
            q = self.query(x, "fine")
        return {k: float(q[k].mean()) for k in ("sdf_coarse", "sdf_mid", "sdf")}

    def inside(self, x: torch.Tensor) -> torch.Tensor:
        """``(N,)`` bool: the point lies in the bounds."""
        return ((x >= self._bounds[0]) & (x <= self._bounds[1])).all(dim=-1)

    def query(self, x: torch.Tensor, stage: str = "fine", coarse: bool = True,
              defer_color: bool = False) -> dict[str, torch.Tensor]:
        """Decode world points ``(N, 3)``.

        Returns ``sdf_coarse``, ``sdf_mid``, ``sdf`` ``(N,)`` (``sdf`` = mid + fine residual
        + the detail hash's, or mid when ``stage == "mid"``) and, for ``stage == "color"``,
        ``color`` ``(N, 3)``.
        ``coarse=False`` skips the coarse decoder (no ``sdf_coarse`` / ``occupancy_coarse``)
        for callers that never read it; the colour decoder needs it, so ``"color"`` always
        decodes it.
        With ``cfg.sdf = False`` the ``sdf*`` keys hold negated occupancy logits (positive in
        free space, zero level = occupancy 0.5) and ``occupancy_coarse``, ``occupancy_mid``,
        ``occupancy`` hold probabilities. Points outside the bounds decode as empty space.
        ``defer_color``: a ``"color"`` query returns the colour decoder's geometry inputs
        ``z0``, ``z1``, ``z2`` ``(N, hidden)`` instead of ``color``, for
        :meth:`decode_color` to decode only the rows a renderer needs.
        """
        if stage not in QUERY_STAGES:
            raise ConfigError("stage", f"unknown stage {stage!r}, expected one of {QUERY_STAGES}")
        if x.dim() != 2 or x.shape[-1] != 3:
            raise ShapeError(f"query points must be (N, 3), got {tuple(x.shape)}")
        chunk = self.cfg.query_chunk
        if x.shape[0] > chunk and not torch.is_grad_enabled():
            # blocks of cfg.query_chunk points keep the MLP activations in the CPU caches:
            # ~1.8x faster renders and meshes (no gain with gradients, which keep them all)
            parts = [self._query(c, stage, coarse, defer_color) for c in torch.split(x, chunk)]
            return {k: torch.cat([p[k] for p in parts]) for k in parts[0]}
        return self._query(x, stage, coarse, defer_color)

    def _query(self, x: torch.Tensor, stage: str, coarse: bool = True,
               defer_color: bool = False) -> dict[str, torch.Tensor]:
        g, d = self.grids, self.decoders
        inside = self.inside(x)
        s_c = z0 = None
        if coarse or stage == "color":
            s_c, z0 = d["coarse"](x, g["coarse"](x))
        f_m = g["mid"](x)
        s_m, z1 = d["mid"](x, f_m)
        if stage == "mid":
            s, z2 = s_m, None
        else:
            r, z2 = d["fine"](x, f_m, g["fine"](x))
            s = s_m + r
            if "detail" in g:
                s = s + g["detail"](x).sum(dim=-1)
        levels = ({} if s_c is None else {"_coarse": s_c}) | {"_mid": s_m, "": s}
        if self.cfg.sdf:
            empty = torch.full_like(s, self.cfg.truncation)
            out = {f"sdf{k}": torch.where(inside, v, empty) for k, v in levels.items()}
        else:
            empty = torch.full_like(s, self.cfg.occupancy_empty_logit)
            out = {}
            for k, v in levels.items():
                logit = torch.where(inside, v, empty)
                out[f"sdf{k}"] = -logit
                out[f"occupancy{k}"] = torch.sigmoid(logit)
        if stage == "color" and defer_color:
            out.update(z0=z0, z1=z1, z2=z2)
        elif stage == "color":
            out["color"] = self.decode_color(x, z0, z1, z2, inside)
        return out

    def decode_color(self, x: torch.Tensor, z0: torch.Tensor, z1: torch.Tensor,
                     z2: torch.Tensor, inside: torch.Tensor | None = None) -> torch.Tensor:
        """Colour ``(N, 3)`` at points ``(N, 3)`` from the geometry decoders' ``z0``, ``z1``,
        ``z2`` rows, e.g. of a deferred query (``query(..., defer_color=True)``): what a
        ``"color"`` query gives. ``inside``: :meth:`inside` of ``x``, when already known."""
        rgb = self.color_decoder(x, z0, z1, z2, self.grids["color"](x))
        inside = self.inside(x) if inside is None else inside
        return torch.where(inside[:, None], rgb, torch.zeros_like(rgb))

    def surface_color(self, x: torch.Tensor, decoder: bool = True) -> torch.Tensor:
        """Colour ``(N, 3)`` at world points ``(N, 3)`` with the geometry read, not trained:
        the geometry decoders' features enter the colour decoder without gradients, so a
        loss on it moves only the colour grid and (``decoder``) the colour decoder (points
        outside the bounds are black)."""
        if x.dim() != 2 or x.shape[-1] != 3:
            raise ShapeError(f"points must be (N, 3), got {tuple(x.shape)}")
        g, d = self.grids, self.decoders
        with torch.no_grad():
            _, z0 = d["coarse"](x, g["coarse"](x))
            f_m = g["mid"](x)
            _, z1 = d["mid"](x, f_m)
            _, z2 = d["fine"](x, f_m, g["fine"](x))
        args = (x, z0, z1, z2, g["color"](x))
        if decoder:
            rgb = self.color_decoder(*args)
        else:  # the decoder's weights read as constants (thread-safe: no flag is toggled)
            weights = {k: v.detach() for k, v in self.color_decoder.named_parameters()}
            rgb = torch.func.functional_call(self.color_decoder, weights, args)
        return torch.where(self.inside(x)[:, None], rgb, torch.zeros_like(rgb))

    def _chunked(self, x: torch.Tensor, stage: str, key: str, chunk: int) -> torch.Tensor:
        if x.shape[0] <= chunk:
            return self.query(x, stage, coarse=False)[key]
        return torch.cat([self.query(c, stage, coarse=False)[key]
                          for c in torch.split(x, chunk)])

    def sdf(self, x: torch.Tensor, chunk: int = 65536) -> torch.Tensor:
        """Fine SDF ``(N,)`` at world points ``(N, 3)`` (mesh extraction, Eikonal)."""
        return self._chunked(x, "fine", "sdf", chunk)

    def color(self, x: torch.Tensor, chunk: int = 65536) -> torch.Tensor:
        """Colour ``(N, 3)`` at world points ``(N, 3)``."""
        return self._chunked(x, "color", "color", chunk)
