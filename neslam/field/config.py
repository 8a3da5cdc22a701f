"""Configuration of the hierarchical neural field."""

from __future__ import annotations

from dataclasses import dataclass, fields

from neslam.errors import ConfigError
from neslam.knobs import check_knobs, knob

STAGES = ("coarse", "mid", "fine", "color")


@dataclass
class FieldConfig:
    """Sizes of the feature grids and decoders; defaults follow NICE-SLAM.

    Voxel sizes are in metres. ``sdf=False`` selects the occupancy variant (the paper's
    "w/o SDF" ablation). ``truncation`` bounds every decoded SDF to ``[-t, t]`` (metres), which
    is also the value reported for points outside the grids (empty space). ``beta_init`` is
    small on purpose: VolSDF density leaks into free space within a few beta of a surface, so
    rays grazing an object stop early (measured in docs/measurements.md, "field.beta_init").
    In a SLAM config this is the typed ``field`` section (``--set field.channels=16``).
    """

    voxel_coarse: float = knob(2.0, "coarse grid voxel", unit="m", lo=0, hi=100, lo_open=True)
    voxel_mid: float = knob(0.32, "mid grid voxel", unit="m", lo=0, hi=100, lo_open=True)
    voxel_fine: float = knob(0.16, "fine grid voxel", unit="m", lo=0, hi=100, lo_open=True)
    voxel_color: float = knob(
        0.16, "colour grid voxel (color_encoding grid)", unit="m", lo=0, hi=100, lo_open=True)
    channels: int = knob(32, "feature channels of the geometry grids", lo=1, hi=1024)
    color_channels: int = knob(
        0, "channels of the dense colour grid; 0 = channels", lo=0, hi=1024)
    color_encoding: str = knob(
        "hash", "colour features: a multi-resolution hash encoding (neslam.field.hashgrid) or "
        "a dense grid of voxel_color (NICE-SLAM's)", choices=("grid", "hash"))
    hash_levels: int = knob(4, "levels of the colour hash encoding", lo=1, hi=64)
    hash_features: int = knob(4, "channels per level of the colour hash", lo=1, hi=64)
    hash_log2_table: int = knob(16, "log2 of the rows per level of the colour hash", lo=4, hi=26)
    hash_coarsest: float = knob(
        0.16, "voxel of the colour hash's coarsest level", unit="m", lo=0, hi=100, lo_open=True)
    hash_finest: float = knob(
        0.02, "voxel of the colour hash's finest level", unit="m", lo=0, hi="hash_coarsest",
        lo_open=True)
    detail_levels: int = knob(
        4, "levels of the geometry detail hash, whose features sum to a residual of the fine "
        "SDF (no decoder); 0 = none", lo=0, hi=64)
    detail_features: int = knob(1, "channels per level of the detail hash", lo=1, hi=64)
    detail_log2_table: int = knob(
        18, "log2 of the rows per level of the detail hash", lo=4, hi=26)
    detail_coarsest: float = knob(
        0.08, "voxel of the detail hash's coarsest level", unit="m", lo=0, hi=100, lo_open=True)
    detail_finest: float = knob(
        0.02, "voxel of the detail hash's finest level", unit="m", lo=0, hi="detail_coarsest",
        lo_open=True)
    hidden: int = knob(32, "hidden width of every decoder", lo=1, hi=1024)
    n_layers: int = knob(5, "hidden layers of the geometry decoders", lo=1, hi=64)
    skip: int = knob(2, "layer that sees the input again; -1 = none", lo=-1, hi=63)
    color_layers: int = knob(5, "hidden layers of the colour decoder", lo=1, hi=64)
    fourier_features: int = knob(
        16, "Gaussian Fourier features of the point fed to each decoder", lo=1, hi=1024)
    fourier_scale: float = knob(
        1.0, "scale of the geometry decoders' Fourier features", unit="1/m", lo=0, hi=1e4)
    color_fourier_scale: float = knob(
        4.0, "scale of the colour decoder's Fourier features", unit="1/m", lo=0, hi=1e4)
    fourier_seed: int = knob(0, "seed of the Fourier feature matrices", lo=0, hi=2**63 - 1)
    sdf: bool = knob(True, "decoders output SDF (NeSLAM); false = occupancy (the w/o SDF "
                           "ablation)")
    beta_init: float = knob(
        0.005, "VolSDF's beta at the start", unit="m", lo=0, hi=10, lo_open=True)
    beta_min: float = knob(
        1e-3, "floor on beta (density |beta| + beta_min)", unit="m", lo=0, hi=10, lo_open=True)
    truncation: float = knob(
        0.3, "decoded SDFs are squashed to [-t, t]; the SDF of empty space outside the grids",
        unit="m", lo=0, hi=100, lo_open=True)
    occupancy_empty_logit: float = knob(
        -20.0, "occupancy logit of empty space (sdf false)", lo=-1e4, hi=0)
    grid_init_std: float = knob(0.01, "std of the grids' random initial features", lo=0, hi=10)
    free_space_init: bool = knob(
        False, "start unobserved space as free space (NeuralField.init_free_space) instead of "
        "the faint fog zero features decode to (off: measured worse, docs/measurements.md)")
    margin: float = knob(
        0.5, "margin of NeuralField.from_points around its points (a SLAM run uses "
        "mapping.bounds_margin)", unit="m", lo=0, hi=100)
    bounds_step: float = knob(
        0.5, "the scene bounds grow in steps of this: every finer grid covers just them",
        unit="m", lo=0, hi=100, lo_open=True)
    max_extent: float = knob(
        100.0, "largest scene extent per axis accepted (a diverged pose fails here)", unit="m",
        lo=0, hi=1e6, lo_open=True)
    color_min_weight: float = knob(
        1e-4, "renders that train no map value (tracking, views, metrics) decode colour only "
        "at samples of larger rendering weight; 0 = at every sample",
        lo=0, hi=1)
    query_chunk: int = knob(
        16384, "points decoded per block by queries without gradients (renders, meshes)",
        lo=1, hi=10**9)
    kernel: str = knob(
        "auto", "auto: decoder layers and grid lookups in fused C kernels where they compile "
        "(float32 CPU); torch: PyTorch ops only", choices=("auto", "torch"))
    seed: int = knob(
        0, "seed of the grids' random initial features (a SLAM run sets it to its own seed)",
        lo=0, hi=2**63 - 1)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self, prefix: str = "") -> None:
        """Every knob against its type and range, then the rules that tie knobs together."""
        check_knobs(self, prefix)
        if self.skip >= self.n_layers:
            raise ConfigError(prefix + "skip", f"must be -1 (none) or in [0, n_layers), got "
                                               f"{self.skip!r}")
        if self.beta_min >= self.beta_init:
            raise ConfigError(prefix + "beta_min", f"must be < beta_init={self.beta_init}")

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
