"""neslam.SLAM fed from memory: frames held as numpy arrays, tracked one at a time, then the
mesh, a render from the map alone and a saved run folder.

    .venv/bin/python examples/streaming.py [OUT]
        (default $NESLAM_EXAMPLE_OUT/streaming or runs/examples/streaming)
"""

import os
import sys
from pathlib import Path

import numpy as np

import neslam
from neslam.data import open_dataset
from neslam.data.synth import generate
from neslam.eval.trajectory import evaluate_trajectory
from neslam.slam import load_config


def main(out: Path) -> None:
    scene = out / "room"
    if not (scene / "groundtruth.txt").is_file():
        generate(scene, n_frames=10, width=80, height=60, seed=0, photo_dir=None,
                 progress=False, overwrite=True)
    ds = open_dataset(scene)
    # what a camera driver would hand over: uint8 RGB, uint16 depth (1/5000 m), a timestamp
    frames = [((f.color * 255 + 0.5).astype(np.uint8), (f.depth * 5000).astype(np.uint16), t)
              for f, t in zip(ds, ds.timestamps())]

    cfg = load_config(None, [
        "dataset=synthetic", "mode=sequential", "threads=1", "tracking.iters=5",
        "mapping.iters=5", "mapping.first_iters=20", "mapping.every=2"])
    with neslam.SLAM(cfg, ds.intrinsics, depth_scale=5000) as slam:
        for k, (color, depth, t) in enumerate(frames):
            # the first frame's known pose anchors the map in the ground truth's frame
            pose = slam.track(color, depth, t, pose=ds[0].pose if k == 0 else None)
        slam.refine_map(10)  # the recording is over: a short pass over every keyframe
        mesh = slam.mesh(voxel=0.08)
        view = slam.render(pose, step=2)
    res = evaluate_trajectory(ds.timestamps(), ds.gt_poses(), ds.timestamps(), slam.poses)
    root = slam.save(out / "run", overwrite=True)
    print(f"tracked {len(frames)} frames from memory: ATE {100 * res['ate']['rmse']:.2f} cm "
          f"(a static camera: {100 * res['static_ate']:.2f} cm)")
    print(f"mesh: {len(mesh.faces)} faces; render of the last pose: colour "
          f"{view['color'].shape}, depth {np.nanmedian(view['depth']):.2f} m median")
    print(f"saved {sorted(p.name for p in root.iterdir())} in {root}")


if __name__ == "__main__":
    default = Path(os.environ.get("NESLAM_EXAMPLE_OUT", "runs/examples")) / "streaming"
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else default)
