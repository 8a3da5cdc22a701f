"""Pick the loader for a dataset folder from the files it holds."""

from __future__ import annotations

from pathlib import Path

from neslam.data.frame import RGBDDataset
from neslam.data.replica import ReplicaDataset
from neslam.data.scannet import ScanNetDataset, scannet_root
from neslam.data.tum import TUMDataset
from neslam.errors import DataError

# layout name -> (what identifies it, for the error message)
LAYOUTS = {
    "tum": "rgb.txt (TUM RGB-D: rgb.txt, depth.txt, groundtruth.txt)",
    "replica": "results/ + traj.txt (Replica, NICE-SLAM layout)",
    "scannet": "color/ + depth/ + pose/ (ScanNet frames, also under frames/)",
}

LOADERS: dict[str, type[RGBDDataset]] = {
    "tum": TUMDataset,
    "replica": ReplicaDataset,
    "scannet": ScanNetDataset,
}


def detect_layout(path: str | Path) -> str:
    """``'tum'``, ``'replica'`` or ``'scannet'``; DataError listing what was looked for."""
    root = Path(path)
    if not root.is_dir():
        raise DataError("dataset folder not found", root)
    if (root / "rgb.txt").is_file():
        return "tum"
    if (root / "results").is_dir() and (root / "traj.txt").is_file():
        return "replica"
    base = scannet_root(root)
    if all((base / sub).is_dir() for sub in ("color", "depth", "pose")):
        return "scannet"
    looked = "; ".join(LAYOUTS.values())
    raise DataError(f"unknown dataset layout; looked for: {looked}", root)


def open_dataset(path: str | Path, resolution: tuple[int, int] | None = None, stride: int = 1,
                 max_frames: int | None = None, **kwargs) -> RGBDDataset:
    """Open a TUM, Replica or ScanNet folder; ``resolution`` is ``(width, height)``.

    Extra keyword arguments go to the loader (e.g. ``depth_scale``).
    """
    loader = LOADERS[detect_layout(path)]
    return loader(path, resolution=resolution, stride=stride, max_frames=max_frames, **kwargs)
