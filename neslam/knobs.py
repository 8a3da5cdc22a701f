"""Config knobs: a dataclass field with its help, unit and valid range or choices.

The one source that every config's ``validate()``, ``neslam config show`` and the README's
knob table are made from (:class:`neslam.slam.config.SLAMConfig`,
:class:`neslam.field.FieldConfig`). A module of its own so that the field package, below the
SLAM system, can declare its knobs without importing it.
"""

from __future__ import annotations

import dataclasses
import math

from neslam.errors import ConfigError

_TYPES = {"int": int, "float": float, "bool": bool, "str": str}


def knob(default, help: str, *, unit: str = "", lo=None, hi=None, lo_open: bool = False,
         choices: tuple | None = None):
    """A config field with its one line of help, its unit and its valid range or choices.
    ``lo`` / ``hi`` may name another field of the same section."""
    meta = {"help": help, "unit": unit, "lo": lo, "hi": hi, "lo_open": lo_open,
            "choices": choices}
    return dataclasses.field(default=default, metadata=meta)


def check_knobs(section, prefix: str = "") -> None:
    """Every knob of the dataclass ``section`` against its declared type (int / float / bool /
    str) and range or choices; a fault is a :class:`ConfigError` naming ``prefix + name``."""
    for f in dataclasses.fields(section):
        meta = f.metadata
        if "help" not in meta:
            continue
        name, value = prefix + f.name, getattr(section, f.name)
        check_type(name, _TYPES.get(f.type if isinstance(f.type, str) else f.type.__name__),
                   value)
        if meta.get("choices") is not None:
            check_choice(name, value, meta["choices"])
        if meta.get("lo") is not None or meta.get("hi") is not None:
            lo, hi = (getattr(section, b) if isinstance(b, str) else b
                      for b in (meta["lo"], meta["hi"]))
            check_range(name, value, -math.inf if lo is None else lo,
                        math.inf if hi is None else hi, meta["lo_open"])


def check_type(name: str, tp, value) -> None:
    """``value`` is of the knob type ``tp`` (an int is a float; a bool is no number)."""
    if tp is None:
        return
    ok = (isinstance(value, bool) if tp is bool
          else isinstance(value, (int, float)) and not isinstance(value, bool) if tp is float
          else isinstance(value, int) and not isinstance(value, bool) if tp is int
          else isinstance(value, tp))
    if not ok:
        raise ConfigError(name, f"expected {tp.__name__}, got {value!r}")


def check_choice(name: str, value, choices) -> None:
    if value not in choices:
        raise ConfigError(name, f"must be one of {list(choices)}, got {value!r}")


def check_range(name, value, lo, hi, lo_open: bool = False) -> None:
    bad = value < lo or value > hi or (lo_open and value <= lo)
    if bad or (isinstance(value, float) and not math.isfinite(value)):
        lo_s = f"> {lo}" if lo_open else f">= {lo}"
        raise ConfigError(name, f"must be {lo_s} and <= {hi}, got {value!r}")
