"""Files shipped inside the package (presets, benchmark configs), found with
``importlib.resources`` so that a wheel install reads the same ones as a checkout."""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

from neslam.errors import DataError


def config_path(*parts: str) -> Path:
    """``neslam/configs/<parts>``, e.g. ``config_path("slam", "tum.yaml")``; an error if the
    installed package lacks it."""
    path = Path(str(files("neslam").joinpath("configs", *parts)))
    if not path.is_file():
        raise DataError("shipped config missing from the installed package (reinstall neslam)",
                        path)
    return path
