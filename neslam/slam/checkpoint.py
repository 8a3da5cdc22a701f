"""Checkpoints of a run: everything the frame loop carries from one frame to the next.

A checkpoint holds the map (grids, decoders, their optimiser state), the keyframes, the poses,
the tracking front end (tracker, odometry, keypoint net), the depth net with their optimisers,
and every random generator, taken at a frame boundary; :func:`restore` puts them back, so a
sequential run resumed from frame ``k`` continues exactly as the uninterrupted run would (the
test kills a run with SIGKILL and compares trajectories bit for bit). The file is a
``torch.save`` pickle, written atomically: load only checkpoints of your own runs.
"""

from __future__ import annotations

import os
import random
from pathlib import Path

import numpy as np
import torch

from neslam.errors import DataError
from neslam.io_utils import atomic_torch_save

FORMAT = 2
CHECKPOINT = "checkpoint.pt"
# what the frame loop carries between frames: NeSLAM attributes, pickled in one call so that
# shared objects (the mapper's field is the field) stay shared
PARTS = ("field", "mapper", "front", "depth_prior", "pixel_selector", "state", "stage_s",
         "_gen_kf", "_gen_prior", "_published", "_map_jobs", "_tracked_map", "_applied",
         "_track_field")


def rng_states(device: torch.device) -> dict:
    states = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(),
              "random": random.getstate()}
    if device.type == "cuda":
        states["cuda"] = torch.cuda.get_rng_state(device)
    return states


def set_rng_states(states: dict, device: torch.device) -> None:
    torch.set_rng_state(states["torch"])
    np.random.set_state(states["numpy"])
    random.setstate(states["random"])
    if "cuda" in states and device.type == "cuda":
        torch.cuda.set_rng_state(states["cuda"], device)


def save_checkpoint(slam, path: str | Path, next_frame: int, dataset: dict) -> int:
    """Write ``slam``'s state before frame ``next_frame`` to ``path`` (atomically); returns
    the bytes written. ``dataset`` describes the frames (see ``NeSLAM.run``)."""
    from neslam import __version__

    data = {
        "format": FORMAT,
        "version": __version__,
        "next_frame": int(next_frame),
        "config": slam.cfg.to_dict(),
        "dataset": dataset,
        "rng": rng_states(slam.device),
        "parts": {name: getattr(slam, name, None) for name in PARTS},
    }
    return atomic_torch_save(data, path)


def load_checkpoint(path: str | Path, map_location=None) -> dict:
    """A checkpoint written by :func:`save_checkpoint`; :class:`DataError` naming the file
    when it is missing, unreadable or of another format."""
    path = Path(path)
    if not path.is_file():
        raise DataError("no checkpoint here (the run stopped before its first one?)", path)
    try:
        data = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as e:  # noqa: BLE001 - any unpickling fault means a bad file
        raise DataError(f"cannot read the checkpoint ({type(e).__name__}: {e})", path) from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise DataError(f"not a neslam checkpoint of format {FORMAT}", path)
    return data


def restore(slam, data: dict) -> int:
    """Put a checkpoint's state into ``slam`` (built with the checkpoint's config); returns
    the frame to continue from."""
    for name, value in data["parts"].items():
        setattr(slam, name, value)
    set_rng_states(data["rng"], slam.device)
    return int(data["next_frame"])


def checkpoint_path(root: str | Path) -> Path:
    return Path(root) / CHECKPOINT


def file_size_mb(path: str | Path) -> float:
    return os.path.getsize(path) / 2**20


class SavedRun:
    """A run folder's checkpoint opened for use after the run (``neslam render`` / ``neslam
    mesh``): ``field``, ``cfg``, ``state`` (poses, keyframes) and the frames' intrinsics."""

    def __init__(self, root: str | Path, device: str = "cpu"):
        from neslam.slam.config import SLAMConfig

        self.root = Path(root)
        if not self.root.is_dir():
            raise DataError("run folder not found", self.root)
        data = load_checkpoint(checkpoint_path(self.root), map_location=device)
        parts = data["parts"]
        if parts.get("field") is None:
            raise DataError("the checkpoint holds no map yet", checkpoint_path(self.root))
        self.cfg = SLAMConfig.from_saved(data["config"])
        self.field = parts["field"].to(device).eval()
        self.state = parts["state"]
        self.next_frame = data["next_frame"]
        self.dataset = data["dataset"]
        self.intrinsics = self.state.keyframes[0].intrinsics

    def pose_of(self, index: int):
        """The ``(4, 4)`` camera-to-world pose of tracked frame ``index``."""
        T = self.state.pose_of(index)
        if T is None:
            done = sorted(self.state.position)
            raise DataError(f"frame {index} was not tracked in this run (frames "
                            f"{done[0]}..{done[-1]})" if done else "no frame was tracked",
                            self.root)
        return T
