"""Floater share of a reconstruction: surface lying in space a camera saw through.

A surface point more than ``tol`` in front of the depth a view measured where it projects
(:func:`neslam.geometry.depth_visibility`) is a free-space violation. The share is counted on
area-uniform surface samples, so it is a percentage of surface area.
"""

from __future__ import annotations

import numpy as np
import torch
import trimesh

from neslam.geometry import Intrinsics, depth_visibility


def floater_share(mesh: trimesh.Trimesh, poses, depths, intrinsics: Intrinsics,
                  tol: float = 0.05, n_points: int = 50_000, seed: int = 0) -> float:
    """Percentage of ``mesh``'s surface area lying > ``tol`` in front of an observed depth.

    Args:
        mesh: the reconstruction (world frame, metres); NaN when it has no face.
        poses: ``(F, 4, 4)`` camera-to-world poses of the views checked (e.g. the keyframes).
        depths: ``(F, H, W)`` their depth in metres (0 = no reading).
        n_points: area-uniform surface samples (drawn with ``seed``).
    """
    if len(mesh.faces) == 0:
        return float("nan")
    pts, _ = trimesh.sample.sample_surface(mesh, n_points, seed=seed)
    _, bad = depth_visibility(torch.as_tensor(np.asarray(pts), dtype=torch.float32),
                              torch.as_tensor(np.asarray(poses), dtype=torch.float32),
                              torch.as_tensor(np.asarray(depths), dtype=torch.float32),
                              intrinsics, front_tol=tol)
    return 100.0 * float(bad.float().mean())
