"""Open an RGB-D dataset folder and print what the loader sees.

    python examples/load_dataset.py [FOLDER]

FOLDER may be a TUM RGB-D sequence, a Replica scene (NICE-SLAM layout) or a ScanNet scene.
Without it, the shared TUM fr1/rpy sample is used if present, else a tiny fake TUM folder
is written to a temporary directory, so the example always runs offline.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from neslam.data import open_dataset
from neslam.data.io import write_color, write_depth
from neslam.errors import NeslamError

SHARED_TUM = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "tum_fr1_rpy_200"


def write_fake_tum(root: Path, n: int = 5, width: int = 64, height: int = 48) -> Path:
    """A few frames of a tilted plane 1-2 m away, seen by a static camera."""
    rng = np.random.default_rng(0)
    rgb, depth = [], []
    u = np.arange(width)[None, :] / width
    plane = np.broadcast_to(1.0 + u, (height, width))
    for i in range(n):
        t = 1000.0 + i / 30
        write_color(root / "rgb" / f"{t:.6f}.png", rng.uniform(0, 1, (height, width, 3)))
        write_depth(root / "depth" / f"{t:.6f}.png", plane, 5000.0)
        rgb.append(f"{t:.6f} rgb/{t:.6f}.png\n")
        depth.append(f"{t:.6f} depth/{t:.6f}.png\n")
    (root / "rgb.txt").write_text("# timestamp filename\n" + "".join(rgb))
    (root / "depth.txt").write_text("# timestamp filename\n" + "".join(depth))
    (root / "groundtruth.txt").write_text(
        "".join(f"{1000.0 + k / 100:.6f} 0 0 0 0 0 0 1\n" for k in range(-5, n * 4)))
    (root / "intrinsics.json").write_text(
        f'{{"fx": 50, "fy": 50, "cx": {(width - 1) / 2}, "cy": {(height - 1) / 2}, '
        f'"width": {width}, "height": {height}}}')
    return root


def describe(path: Path) -> None:
    ds = open_dataset(path)
    k = ds.intrinsics
    print(f"{path}: {type(ds).__name__}, {len(ds)} frames")
    print(f"intrinsics: fx={k.fx:.2f} fy={k.fy:.2f} cx={k.cx:.2f} cy={k.cy:.2f} "
          f"{k.width}x{k.height}")
    if hasattr(ds, "summary"):
        s = ds.summary()
        print(f"associated {s['n_associated']} of {s['n_rgb']} colour / {s['n_depth']} depth, "
              f"ground truth for {s['n_with_gt']} ({100 * s['gt_coverage']:.1f}%)")
    f = ds[0]
    valid = f.depth[f.depth > 0]
    print(f"frame 0 (t={f.timestamp:.6f}): colour {f.color.shape} {f.color.dtype}, "
          f"depth valid {100 * valid.size / f.depth.size:.1f}%", end="")
    if valid.size:
        print(f", min {valid.min():.3f} m, median {np.median(valid):.3f} m, "
              f"max {valid.max():.3f} m")
    else:
        print()
    print(f"pose: {'none' if f.pose is None else np.round(f.pose[:3, 3], 4).tolist()}")


def main(argv: list[str]) -> int:
    try:
        if len(argv) > 1:
            describe(Path(argv[1]))
        elif (Path(os.environ.get("NESLAM_TUM_RPY", SHARED_TUM)) / "rgb.txt").is_file():
            describe(Path(os.environ.get("NESLAM_TUM_RPY", SHARED_TUM)))
        else:
            with tempfile.TemporaryDirectory() as tmp:
                describe(write_fake_tum(Path(tmp) / "fake_tum"))
    except NeslamError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
