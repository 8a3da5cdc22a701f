"""``neslam render RUN``: colour, depth and uncertainty rendered from a run's map alone."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", help="run folder (with checkpoint.pt)")
    what = p.add_mutually_exclusive_group()
    what.add_argument("--frames", help="tracked frame indices, e.g. 0,10,20 (default: 3 spread "
                                       "over the run)")
    what.add_argument("--pose", help="poses to render: a TUM trajectory file or one 4x4 "
                                     "camera-to-world matrix")
    p.add_argument("--step", type=int, default=1, help="render every k-th pixel (default 1)")
    p.add_argument("--out", help="folder for the PNGs (default RUN/rendered)")
    p.add_argument("--device", default="cpu")


def parse_frames(text: str) -> list[int]:
    from neslam.errors import ConfigError

    try:
        frames = [int(v) for v in text.replace(" ", "").split(",") if v]
    except ValueError:
        raise ConfigError("frames", f"expected comma-separated frame indices, got '{text}'") \
            from None
    if not frames:
        raise ConfigError("frames", "no frame index given")
    return frames


def read_poses(path: str | Path) -> list:
    """Camera-to-world ``(4, 4)`` poses from a TUM trajectory, or one 4x4 matrix file."""
    import numpy as np
    import torch

    from neslam.data.io import read_matrix
    from neslam.data.trajectory import read_tum_trajectory
    from neslam.errors import DataError

    path = Path(path)
    if not path.is_file():
        raise DataError("pose file not found", path)
    rows = [r for r in path.read_text().splitlines() if r.strip() and not r.startswith("#")]
    if rows and len(rows[0].replace(",", " ").split()) == 8:
        _, poses = read_tum_trajectory(path)
        return [torch.from_numpy(np.asarray(T, dtype=np.float64)) for T in poses]
    return [torch.from_numpy(read_matrix(path, shapes=((4, 4),)).astype(np.float64))]


def main(args: argparse.Namespace) -> int:
    import numpy as np

    from neslam.errors import ConfigError
    from neslam.slam.checkpoint import SavedRun
    from neslam.slam.outputs import RunFolder, render_unguided
    from neslam.slam.system import check_device

    if args.step < 1:
        raise ConfigError("step", f"must be >= 1, got {args.step}")
    check_device(args.device)
    run = SavedRun(args.run, args.device)
    if args.pose:
        views = [(f"pose_{k:03d}", T) for k, T in enumerate(read_poses(args.pose))]
    else:
        done = sorted(run.state.position)
        frames = parse_frames(args.frames) if args.frames else \
            sorted({done[int(p)] for p in np.linspace(0, len(done) - 1, min(3, len(done)))})
        views = [(f"frame_{i:05d}", run.pose_of(i)) for i in frames]
    out = RunFolder(Path(args.out) if args.out else run.root / "rendered")
    intr = run.intrinsics.subsample(args.step)
    for name, T in views:
        img = render_unguided(run.field, T, intr, run.cfg)
        paths = out.write_render(0, *(img[k].cpu().numpy() for k in ("color", "depth", "std")),
                                 max_depth=run.cfg.render.far, stem=name)
        print(f"{name}: " + ", ".join(str(p) for p in paths))
    return 0
