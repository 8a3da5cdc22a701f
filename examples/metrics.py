"""The metrics of neslam.eval on a noisy trajectory, two tiny meshes and a pair of images.

Uses the shared TUM fr1/rpy ground truth if present (else a generated circle), makes a noisy
estimate in another world frame, and prints ATE / RPE / static-camera score, mesh accuracy /
completion, the floater share of a mesh and depth L1 / PSNR. Offline, a few seconds:
python examples/metrics.py
"""

import os
from pathlib import Path

import numpy as np
import torch
import trimesh

from neslam.data.trajectory import read_tum_trajectory
from neslam.eval import depth_l1_cm, evaluate_trajectory, floater_share, mesh_metrics, psnr
from neslam.geometry import Intrinsics, make_pose, so3_exp

TUM = Path(os.environ.get("NESLAM_TUM_RPY", Path(__file__).resolve().parents[2] / "shared"
                          / "data" / "tum_fr1_rpy_200"))


def ground_truth():
    """GT stamps (N,) and poses (N, 4, 4): the TUM sample if present, else a circle."""
    if (TUM / "groundtruth.txt").is_file():
        return "TUM fr1/rpy", *read_tum_trajectory(TUM / "groundtruth.txt")
    n = 300
    a = np.linspace(0, 2 * np.pi, n)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = so3_exp(torch.from_numpy(np.stack([0 * a, a, 0 * a], 1))).numpy()
    T[:, :3, 3] = np.stack([np.cos(a), np.sin(a), 0 * a], 1)
    return "generated circle", np.arange(n) / 30.0, T


def noisy_estimate(stamps, poses, rng, sigma_t=0.01, sigma_r=0.005):
    """Every third GT pose, jittered in time, with position / rotation noise, in a new frame."""
    idx = np.arange(0, len(poses), 3)
    P = torch.from_numpy(poses[idx].copy())
    P[:, :3, :3] = P[:, :3, :3] @ so3_exp(torch.from_numpy(rng.normal(scale=sigma_r,
                                                                       size=(len(idx), 3))))
    P[:, :3, 3] += torch.from_numpy(rng.normal(scale=sigma_t, size=(len(idx), 3)))
    world = make_pose(so3_exp(torch.tensor([[0.0, 0.0, 1.2]], dtype=torch.float64)),
                      torch.tensor([[2.0, 0.0, -1.0]], dtype=torch.float64))[0]
    return stamps[idx] + rng.uniform(-0.003, 0.003, len(idx)), (world @ P).numpy()


def main() -> None:
    rng = np.random.default_rng(0)
    name, gt_t, gt_p = ground_truth()
    est_t, est_p = noisy_estimate(gt_t, gt_p, rng)
    res = evaluate_trajectory(gt_t, gt_p, est_t, est_p, align="se3", max_dt=0.02)
    a, r = res["ate"], res["rpe"]
    print(f"trajectory: {name}, {res['n_matched']} of {res['n_est']} poses matched")
    print(f"  ATE rmse {a['rmse'] * 100:.2f} cm (mean {a['mean'] * 100:.2f}, "
          f"max {a['max'] * 100:.2f}); static camera would score {res['static_ate'] * 100:.2f} cm"
          f"{'  <- nothing tracked!' if res['nothing_tracked'] else ''}")
    print(f"  RPE (1 frame) trans rmse {r['trans_rmse'] * 100:.2f} cm, "
          f"rot rmse {r['rot_rmse']:.3f} deg over {r['n']} pairs")
    still = np.tile(np.eye(4), (len(est_t), 1, 1))
    res0 = evaluate_trajectory(gt_t, gt_p, est_t, still)
    print(f"  a camera that never moves: ATE {res0['ate']['rmse'] * 100:.2f} cm, "
          f"nothing_tracked={res0['nothing_tracked']}")

    gt_mesh = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    rec_mesh = trimesh.creation.icosphere(subdivisions=3, radius=0.6)
    m = mesh_metrics(gt_mesh, rec_mesh, n_points=50_000)
    print(f"mesh (unit cube vs sphere r=0.6): accuracy {m['accuracy_cm']:.2f} cm, "
          f"completion {m['completion_cm']:.2f} cm, ratio {m['completion_ratio']:.1f} %")

    # a camera saw a wall 2 m away; the mesh has that wall and a blob 1 m in front of it
    wall = trimesh.creation.box(extents=(2.0, 2.0, 1e-3))
    wall.apply_translation([0.0, 0.0, 2.0])
    blob = trimesh.creation.icosphere(subdivisions=2, radius=0.2)
    blob.apply_translation([0.0, 0.0, 1.0])
    cam = Intrinsics(80.0, 80.0, 79.5, 59.5, 160, 120)
    share = floater_share(trimesh.util.concatenate([wall, blob]), np.eye(4)[None],
                          np.full((1, 120, 160), 2.0), cam)
    print(f"floaters: {share:.1f} % of the mesh area lies in space the camera saw through "
          f"(the blob: {100 * blob.area / (blob.area + wall.area):.1f} % of the area)")

    depth = rng.uniform(0.5, 3.0, size=(120, 160))
    depth[:10] = 0.0  # a band without sensor readings is ignored
    color = rng.uniform(size=(120, 160, 3))
    print(f"image: depth L1 {depth_l1_cm(depth + rng.normal(0, 0.02, depth.shape), depth):.2f} cm,"
          f" PSNR {psnr(np.clip(color + rng.normal(0, 0.03, color.shape), 0, 1), color):.2f} dB")


if __name__ == "__main__":
    main()
