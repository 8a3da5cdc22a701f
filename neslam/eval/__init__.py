"""Evaluation metrics: trajectories (ATE / RPE, evo-compatible), meshes and images.

Pure math lives in :mod:`trajectory`, :mod:`reconstruction` and :mod:`image`; file handling
and the ``neslam eval`` command in :mod:`cli`.
"""

from neslam.eval.floaters import floater_share
from neslam.eval.image import depth_l1_cm, psnr
from neslam.eval.reconstruction import load_mesh, mesh_metrics
from neslam.eval.trajectory import (
    align_trajectory,
    associate,
    ate,
    evaluate_trajectory,
    rpe,
    static_camera_ate,
)

__all__ = [
    "align_trajectory", "associate", "ate", "depth_l1_cm", "evaluate_trajectory",
    "floater_share", "load_mesh",
    "mesh_metrics", "psnr", "rpe", "static_camera_ate",
]
