"""Classical baselines on a synthetic room: track with ORB and OpenCV odometry, fuse a TSDF.

    .venv/bin/python examples/baselines.py [OUT]
        (default $NESLAM_EXAMPLE_OUT/baselines or runs/examples/baselines)
"""

import os
import sys
from pathlib import Path

import torch

from neslam.baselines import (
    DenseOdometry,
    ORBOdometry,
    TSDFConfig,
    fuse_dataset,
    run_tracker,
    save_result,
    write_mesh_ply,
)
from neslam.data import open_dataset
from neslam.data.synth import generate
from neslam.eval.reconstruction import mesh_metrics
from neslam.eval.trajectory import evaluate_trajectory


def main(out: Path) -> None:
    scene = out / "room"
    if not (scene / "groundtruth.txt").is_file():
        generate(scene, n_frames=20, width=320, height=240, seed=0, overwrite=True)
    ds = open_dataset(scene)
    gt = ds.gt_poses()
    for name, tracker in (("orb", ORBOdometry()), ("odometry", DenseOdometry())):
        res = run_tracker(tracker, ds, name)
        save_result(res, out / name)
        ev = evaluate_trajectory(ds.timestamps(), gt, res.timestamps, res.poses)
        print(f"{name:9s} ATE RMSE {ev['ate']['rmse'] * 100:.2f} cm, "
              f"{res.frames_lost} frames lost, {res.summary()['seconds_per_frame']:.3f} s/frame")
    vol = fuse_dataset(ds, gt, TSDFConfig(voxel_size=0.03))
    mesh = vol.mesh()
    write_mesh_ply(out / "tsdf_gt.ply", *mesh)
    m = mesh_metrics(scene / "mesh.ply", out / "tsdf_gt.ply", n_points=20_000,
                     cull_poses=gt[::5], intrinsics=ds.intrinsics)
    print(f"TSDF at GT poses: Acc {m['accuracy_cm']:.2f} cm, Comp {m['completion_cm']:.2f} cm, "
          f"Comp-ratio {m['completion_ratio']:.1f} %")


if __name__ == "__main__":
    torch.set_num_threads(1)  # small tensor ops: extra threads only contend on a busy machine
    default = Path(os.environ.get("NESLAM_EXAMPLE_OUT", "runs/examples")) / "baselines"
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else default)
