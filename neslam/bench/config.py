"""The benchmark configuration: which datasets, which methods, where outputs go.

Parsed and checked in full before anything runs, so that a typo fails in a second with the
field named (``methods[2].type``), not after an hour of baselines.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import yaml

from neslam.errors import ConfigError, DataError

METHOD_TYPES = ("orb", "odometry", "colmap", "tsdf", "neslam")


@dataclass
class DatasetSpec:
    name: str
    synth: dict | None = None  # neslam.data.synth.generate arguments
    path: str | None = None
    resolution: tuple[int, int] | None = None
    stride: int = 1
    max_frames: int | None = None
    optional: bool = False  # a missing folder is skipped (noted) instead of an error


@dataclass
class MethodSpec:
    name: str
    type: str
    options: dict = field(default_factory=dict)  # the baseline's config dataclass fields
    poses: str = "gt"  # tsdf: "gt" or the name of a method row whose trajectory is fused
    set: list[str] = field(default_factory=list)  # neslam: "a.b=c" overrides (ablations)
    config: str | None = None  # neslam: YAML
    datasets: list[str] | None = None  # run only on these dataset names
    repeats: int | None = None  # timing repeats; default the suite's
    system: str | None = None  # neslam: a system preset (neslam, nice-slam) under ``set``


@dataclass
class BenchConfig:
    datasets: list[DatasetSpec]
    methods: list[MethodSpec]
    cache: str = "runs/bench_cache"  # synthetic scenes are generated here once
    reference: str = "odometry"  # timing ratios are against this method on the same dataset
    repeats: int = 1
    rpe_delta: int = 30  # frames
    mesh_points: int = 100_000
    mesh_threshold: float = 0.05
    device: str = "cpu"
    seed: int = 0
    seeds: list[int] | None = None  # every pair runs once per seed; None: just [seed]


def _check_keys(d: dict, allowed, where: str) -> None:
    if not isinstance(d, dict):
        raise ConfigError(where, f"must be a mapping, got {type(d).__name__}")
    extra = set(d) - set(allowed)
    if extra:
        raise ConfigError(f"{where}.{sorted(extra)[0]}", f"unknown key; known: {sorted(allowed)}")


def _pos_int(v, where: str, allow_none: bool = False):
    if v is None and allow_none:
        return None
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise ConfigError(where, f"must be an integer >= 1, got {v!r}")
    return v


def check_seeds(v, where: str = "seeds") -> list[int]:
    """``v`` as a list of seeds: non-empty, distinct integers >= 0 (each names one run)."""
    if not isinstance(v, list) or not v:
        raise ConfigError(where, f"must be a non-empty list of integers, got {v!r}")
    bad = [s for s in v if isinstance(s, bool) or not isinstance(s, int) or s < 0]
    if bad:
        raise ConfigError(where, f"seeds must be integers >= 0, got {bad[0]!r}")
    dup = sorted({s for s in v if v.count(s) > 1})
    if dup:
        raise ConfigError(where, f"duplicate seed(s) {dup}")
    return list(v)


def seeds_from_text(text: str, where: str = "--seeds") -> list[int]:
    """``"0,1,2"`` -> ``[0, 1, 2]`` (the CLI's form), checked as :func:`check_seeds`."""
    try:
        seeds = [int(s) for s in text.split(",")]
    except ValueError:
        raise ConfigError(where, f"must be comma-separated integers such as 0,1,2, "
                                 f"got {text!r}") from None
    return check_seeds(seeds, where)


def parse_dataset(d: dict, i: int) -> DatasetSpec:
    where = f"datasets[{i}]"
    _check_keys(d, DatasetSpec.__dataclass_fields__, where)
    if "name" not in d or not isinstance(d["name"], str) or not d["name"]:
        raise ConfigError(f"{where}.name", "a non-empty name is required")
    if (d.get("synth") is None) == (d.get("path") is None):
        raise ConfigError(where, "give exactly one of 'synth' (generated) or 'path' (a folder)")
    if d.get("synth") is not None:
        _check_keys(d["synth"], ("frames", "width", "height", "seed", "noise", "scene",
                                 "noise_scale"), f"{where}.synth")
    res = d.get("resolution")
    if res is not None:
        if not (isinstance(res, (list, tuple)) and len(res) == 2):
            raise ConfigError(f"{where}.resolution", f"must be [width, height], got {res!r}")
        res = (_pos_int(res[0], f"{where}.resolution"), _pos_int(res[1], f"{where}.resolution"))
    return DatasetSpec(name=d["name"], synth=d.get("synth"), path=d.get("path"), resolution=res,
                       stride=_pos_int(d.get("stride", 1), f"{where}.stride"),
                       max_frames=_pos_int(d.get("max_frames"), f"{where}.max_frames", True),
                       optional=bool(d.get("optional", False)))


def parse_method(d: dict, i: int) -> MethodSpec:
    where = f"methods[{i}]"
    _check_keys(d, MethodSpec.__dataclass_fields__, where)
    if "name" not in d or not isinstance(d["name"], str) or not d["name"]:
        raise ConfigError(f"{where}.name", "a non-empty name is required")
    if d.get("type") not in METHOD_TYPES:
        raise ConfigError(f"{where}.type", f"must be one of {METHOD_TYPES}, got {d.get('type')!r}")
    opts = d.get("options") or {}
    _check_keys(opts, opts.keys(), f"{where}.options")
    sets = d.get("set") or []
    if isinstance(sets, dict):  # {a.b: c} is accepted as well as ["a.b=c"]
        sets = [f"{k}={v}" for k, v in sets.items()]
    if not all(isinstance(s, str) and "=" in s for s in sets):
        raise ConfigError(f"{where}.set", f"must be a list of 'key=value', got {sets!r}")
    system = d.get("system")
    if system is not None:
        from neslam.slam.config import SYSTEMS

        if d["type"] != "neslam" or system not in SYSTEMS:
            raise ConfigError(f"{where}.system", f"one of {list(SYSTEMS)}, for neslam rows "
                                                 f"only, got {system!r}")
    ds = d.get("datasets")
    if ds is not None and not (isinstance(ds, list) and all(isinstance(x, str) for x in ds)):
        raise ConfigError(f"{where}.datasets", f"must be a list of dataset names, got {ds!r}")
    return MethodSpec(name=d["name"], type=d["type"], options=dict(opts),
                      poses=str(d.get("poses", "gt")), set=list(sets), config=d.get("config"),
                      datasets=ds, repeats=_pos_int(d.get("repeats"), f"{where}.repeats", True),
                      system=system)


def parse_config(data: dict) -> BenchConfig:
    _check_keys(data, BenchConfig.__dataclass_fields__, "bench")
    if not data.get("datasets"):
        raise ConfigError("datasets", "at least one dataset is required")
    if not data.get("methods"):
        raise ConfigError("methods", "at least one method is required")
    datasets = [parse_dataset(d, i) for i, d in enumerate(data["datasets"])]
    methods = [parse_method(m, i) for i, m in enumerate(data["methods"])]
    for kind, items in (("datasets", datasets), ("methods", methods)):
        names = [x.name for x in items]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ConfigError(kind, f"duplicate name(s) {sorted(dup)}")
    known = {m.name for m in methods}
    for i, m in enumerate(methods):
        if m.type == "tsdf" and m.poses != "gt" and m.poses not in known:
            raise ConfigError(f"methods[{i}].poses", f"'gt' or a method name, got '{m.poses}'")
    rest = {k: v for k, v in data.items() if k not in ("datasets", "methods")}
    cfg = BenchConfig(datasets=datasets, methods=methods, **rest)
    _pos_int(cfg.repeats, "repeats")
    _pos_int(cfg.rpe_delta, "rpe_delta")
    if cfg.seeds is not None:  # null / absent: the one `seed`
        cfg.seeds = check_seeds(cfg.seeds)
    return cfg


def load_bench_config(path: str | Path) -> BenchConfig:
    path = Path(path)
    if not path.is_file():
        raise DataError("benchmark config not found", path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        line = getattr(getattr(e, "problem_mark", None), "line", None)
        raise DataError(f"invalid YAML: {e}", path, None if line is None else line + 1) from None
    return parse_config(data)


def resolve_path(p: str) -> Path:
    """A dataset or cache path as given: absolute, or relative to the working directory (as
    the shipped configs are written for a checkout's root)."""
    return Path(p).expanduser()
