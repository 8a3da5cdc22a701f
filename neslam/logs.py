"""Logging: the command line's verbosity, and every run folder's ``log.txt``.

Everything neslam logs goes to the ``neslam`` logger. :func:`configure` gives it a stderr
handler (``-q`` errors only and no progress bars, default warnings, ``-v`` notes, ``-vv``
debug); :func:`run_log` writes every record of a run (notes, warnings, Python warnings) into
the run folder's ``log.txt`` after a header with the command, the machine, the package
versions and the config.
"""

from __future__ import annotations

import contextlib
import logging
import os
import platform
import sys
import time
from pathlib import Path

LOGGER = "neslam"
_LEVELS = {-1: logging.ERROR, 0: logging.WARNING, 1: logging.INFO, 2: logging.DEBUG}


class _Stderr(logging.StreamHandler):
    """A stream handler on whatever ``sys.stderr`` is when a record comes (tests swap it)."""

    def __init__(self):
        super().__init__()
        self.setFormatter(logging.Formatter("neslam: %(levelname)s: %(message)s"))

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, _value):
        pass


def configure(verbosity: int = 0) -> None:
    """The ``neslam`` logger's stderr handler at ``verbosity`` (-1 quiet .. 2 debug)."""
    logger = logging.getLogger(LOGGER)
    logger.setLevel(logging.DEBUG)  # handlers filter; run logs take notes at any verbosity
    handler = next((h for h in logger.handlers if isinstance(h, _Stderr)), None)
    if handler is None:
        handler = _Stderr()
        logger.addHandler(handler)
    handler.setLevel(_LEVELS[max(-1, min(2, verbosity))])
    global _QUIET
    _QUIET = verbosity < 0


_QUIET = False  # -q: no progress bars


def progress_bar(iterable=None, **kwargs):
    """``tqdm(iterable, **kwargs)``, hidden under ``-q``: every progress bar of neslam."""
    from tqdm import tqdm

    kwargs["disable"] = bool(kwargs.get("disable")) or _QUIET
    return tqdm(iterable, **kwargs)


class _FileLog(logging.Handler):
    """Each record appended to a text file and flushed (a killed run keeps its log)."""

    def __init__(self, path: Path):
        super().__init__(logging.DEBUG)
        self.file = open(path, "a", encoding="utf-8")
        self.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s",
                                            "%Y-%m-%dT%H:%M:%S"))

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.file.write(self.format(record) + "\n")
            self.file.flush()
        except Exception:  # noqa: BLE001 - logging must never stop a run
            self.handleError(record)

    def close(self) -> None:
        self.file.close()
        super().close()


def _version(module: str) -> str:
    try:
        from importlib.metadata import version

        return version(module)
    except Exception:  # noqa: BLE001 - a missing package is reported, not fatal
        return "not installed"


def environment() -> list[str]:
    """Lines naming the machine and the versions of what a run depends on."""
    import torch

    from neslam import __version__

    cuda = (f"{torch.cuda.get_device_name(0)} (CUDA {torch.version.cuda})"
            if torch.cuda.is_available() else "none")
    packages = {name: _version(dist) for name, dist in (
        ("numpy", "numpy"), ("opencv", "opencv-contrib-python-headless"), ("kornia", "kornia"),
        ("trimesh", "trimesh"), ("scipy", "scipy"), ("pycolmap", "pycolmap"))}
    return [
        f"neslam {__version__}, python {platform.python_version()}, torch {torch.__version__} "
        f"({torch.get_num_threads()} threads)",
        "packages: " + ", ".join(f"{k} {v}" for k, v in packages.items()),
        f"machine: {platform.node()}, {platform.platform()}, {os.cpu_count()} CPUs, GPU: {cuda}",
    ]


@contextlib.contextmanager
def run_log(path: str | Path, header: list[str]):
    """Append ``header`` and then every record of the ``neslam`` logger and of Python's
    warnings to ``path`` while the block runs."""
    path = Path(path)
    logger = logging.getLogger(LOGGER)
    handler = _FileLog(path)
    with open(path, "a", encoding="utf-8") as f:
        f.write("".join(f"{line}\n" for line in
                        [f"--- {time.strftime('%Y-%m-%dT%H:%M:%S')}", *header]))
    warn_logger = logging.getLogger("py.warnings")
    level = logger.level
    logger.setLevel(min(level or logging.DEBUG, logging.DEBUG))
    logger.addHandler(handler)
    warn_logger.addHandler(handler)
    logging.captureWarnings(True)
    try:
        yield
    finally:
        logging.captureWarnings(False)
        warn_logger.removeHandler(handler)
        logger.removeHandler(handler)
        logger.setLevel(level)
        handler.close()
