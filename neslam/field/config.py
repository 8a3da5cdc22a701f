"""Configuration of the hierarchical neural field."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from neslam.errors import ConfigError

STAGES = ("coarse", "mid", "fine", "color")


@dataclass
class FieldConfig:
    """Sizes of the feature grids and decoders; defaults follow NICE-SLAM.

    Voxel sizes are in metres. ``sdf=False`` selects the occupancy variant (the paper's
    "w/o SDF" ablation). ``truncation`` bounds every decoded SDF to ``[-t, t]`` (metres), which
    is also the value reported for points outside the grids (empty space).

    ``beta_init`` is small on purpose: VolSDF density leaks into free space within a few beta
    of a surface, so rays grazing an object stop early. On the analytic room of
    ``examples/render_field.py`` the mean depth error is 8.5 / 4.8 / 2.8 / 2.0 cm for
    beta = 0.02 / 0.01 / 0.005 / 0.0025 m (median 1.3 / 0.7 / 0.4 / 0.3 cm).
    """

    voxel_coarse: float = 2.0
    voxel_mid: float = 0.32
    voxel_fine: float = 0.16
    voxel_color: float = 0.16
    channels: int = 32
    color_channels: int = 0  # channels of the colour grid; 0 = `channels`
    # "hash": a multi-resolution hash encoding (neslam.field.hashgrid) of hash_levels levels
    # from hash_coarsest to hash_finest metres, 2^hash_log2_table rows of hash_features
    # channels each; "grid": a dense grid of voxel_color (NICE-SLAM's)
    color_encoding: str = "hash"
    hash_levels: int = 4
    hash_features: int = 4
    hash_log2_table: int = 16
    hash_coarsest: float = 0.16
    hash_finest: float = 0.02
    hidden: int = 32
    n_layers: int = 5
    skip: int = 2
    color_layers: int = 5
    fourier_features: int = 16
    fourier_scale: float = 1.0
    color_fourier_scale: float = 4.0
    fourier_seed: int = 0
    sdf: bool = True
    beta_init: float = 0.005
    beta_min: float = 1e-3
    truncation: float = 0.3
    occupancy_empty_logit: float = -20.0
    grid_init_std: float = 0.01
    # start unobserved space as free space (NeuralField.init_free_space) instead of the faint
    # fog zero features decode to. Off: measured worse, mapping-only 40 frames at 320x240,
    # Depth L1 16.3 -> 20.6 cm on tum_fr1_rpy_200 and 2.3 -> 3.4 cm on the synthetic room
    free_space_init: bool = False
    margin: float = 0.5
    # the scene bounds grow in steps of this (metres): every finer grid covers just them
    bounds_step: float = 0.5
    max_extent: float = 100.0
    # points decoded per block by queries without gradients (renders, meshes)
    query_chunk: int = 16384
    # "auto": the decoders' hidden layers and the grid lookups run in fused C kernels where
    # they compile (neslam.field.fused; float32 on the CPU); "torch": PyTorch ops only
    kernel: str = "auto"
    seed: int = 0

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        for name in ("voxel_coarse", "voxel_mid", "voxel_fine", "voxel_color", "beta_init",
                     "beta_min", "truncation", "max_extent", "bounds_step"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(name, f"must be a finite number > 0, got {v!r}")
        for name in ("channels", "hidden", "n_layers", "color_layers", "fourier_features"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ConfigError(name, f"must be an integer >= 1, got {v!r}")
        if not (isinstance(self.skip, int) and -1 <= self.skip < self.n_layers):
            raise ConfigError("skip", f"must be -1 (none) or in [0, n_layers), got {self.skip!r}")
        if self.color_encoding not in ("grid", "hash"):
            raise ConfigError("color_encoding", f"must be 'grid' or 'hash', got "
                                                f"{self.color_encoding!r}")
        for name in ("hash_levels", "hash_features"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 1 <= v <= 64):
                raise ConfigError(name, f"must be an integer in [1, 64], got {v!r}")
        if not (isinstance(self.hash_log2_table, int) and 4 <= self.hash_log2_table <= 26):
            raise ConfigError("hash_log2_table", f"must be an integer in [4, 26], got "
                                                 f"{self.hash_log2_table!r}")
        if not (0 < self.hash_finest <= self.hash_coarsest < math.inf):
            raise ConfigError("hash_finest", f"must satisfy 0 < hash_finest <= hash_coarsest, "
                                             f"got {self.hash_finest}, {self.hash_coarsest}")
        if not (isinstance(self.color_channels, int) and self.color_channels >= 0):
            raise ConfigError("color_channels", f"must be an integer >= 0, got "
                                                f"{self.color_channels!r}")
        if not (isinstance(self.query_chunk, int) and self.query_chunk >= 1):
            raise ConfigError("query_chunk", f"must be an integer >= 1, got "
                                             f"{self.query_chunk!r}")
        if self.kernel not in ("auto", "torch"):
            raise ConfigError("kernel", f"must be 'auto' or 'torch', got {self.kernel!r}")
        if self.margin < 0 or self.grid_init_std < 0:
            raise ConfigError("margin", "margin and grid_init_std must be >= 0")
        if self.beta_min >= self.beta_init:
            raise ConfigError("beta_min", f"must be < beta_init={self.beta_init}")

    def grid_channels(self, level: str) -> int:
        """Feature channels of the grid of ``level``."""
        if level == "color" and self.color_encoding == "hash":
            return self.hash_levels * self.hash_features
        if level == "color" and self.color_channels > 0:
            return self.color_channels
        return self.channels

    def voxel(self, level: str) -> float:
        if level not in STAGES:
            raise ConfigError("stage", f"unknown grid level {level!r}, expected one of {STAGES}")
        return float(getattr(self, f"voxel_{level}"))

    def decoder_signature(self) -> dict:
        """The fields a pretrained geometry-decoder file must agree with."""
        keys = ("channels", "hidden", "n_layers", "skip", "fourier_features", "fourier_scale",
                "fourier_seed", "sdf", "truncation")
        return {k: getattr(self, k) for k in keys}

    @classmethod
    def from_dict(cls, d: dict) -> FieldConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ConfigError(unknown[0], f"unknown FieldConfig field (known: {sorted(known)})")
        return cls(**d)
