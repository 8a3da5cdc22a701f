"""Generate a small synthetic room in a temporary folder and print what it contains.

    python examples/synthetic_scene.py [--frames 10] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from neslam.data import open_dataset
from neslam.data.synth import generate


def describe(root: Path) -> None:
    meta = json.loads((root / "meta.json").read_text())
    ds = open_dataset(root)
    poses = ds.gt_poses()
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1) * 100
    missing, err = [], []
    for frame in ds:
        valid = frame.depth > 0
        missing.append(1 - valid.mean())
        err.append(np.abs(frame.depth - frame.depth_clean)[valid].mean() * 1000)
    t = meta["timings"]
    print(f"scene        {root}")
    print(f"frames       {len(ds)} at {meta['width']}x{meta['height']}, seed {meta['seed']}, "
          f"noise '{meta['noise']['preset']}'")
    print(f"room         {np.round(meta['room']['size'], 2).tolist()} m, "
          f"{meta['room']['n_faces']} faces, textures: {meta['textures']['source']}")
    print(f"clean depth  {meta['stats']['depth_min']:.2f} .. {meta['stats']['depth_max']:.2f} m")
    print(f"noisy depth  {100 * np.mean(missing):.1f}% missing, mean |noisy - clean| "
          f"{np.mean(err):.1f} mm")
    print(f"camera step  {steps.mean():.2f} cm/frame (max {steps.max():.2f})")
    print(f"time         {t['total_s']:.2f} s total, {t['per_frame_ms']:.0f} ms/frame "
          f"({meta['ray_backend']} ray casting)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--keep", type=Path, help="write here instead of a temporary folder")
    args = ap.parse_args()
    if args.keep:
        describe(generate(args.keep, n_frames=args.frames, seed=args.seed))
        return
    with tempfile.TemporaryDirectory() as tmp:
        describe(generate(Path(tmp) / "room", n_frames=args.frames, seed=args.seed))


if __name__ == "__main__":
    main()
