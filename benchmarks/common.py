"""Pieces the benchmark scripts share."""

from __future__ import annotations

from pathlib import Path


def synthetic_room(out: Path, n_frames: int) -> Path:
    """The seed-0 320x240 synthetic room of ``n_frames`` under ``out``, generated once and
    reused by later invocations with the same ``out``."""
    from neslam.data.synth import generate

    room = Path(out) / f"room{n_frames}"
    if not (room / "rgb.txt").is_file():
        generate(room, n_frames=n_frames, width=320, height=240, seed=0, noise="default",
                 overwrite=True)
    return room
