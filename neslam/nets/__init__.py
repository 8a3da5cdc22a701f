"""Learned components shipped with neslam: the depth completion network and the keypoint
network with its NeRF-based refiner.

Names resolve lazily (PEP 562), so ``import neslam.nets`` stays cheap and each network's
module is imported only when one of its names is used.
"""

from __future__ import annotations

import importlib

# exported name -> module that defines it
_EXPORTS: dict[str, str] = {
    "DepthCompletionNet": "neslam.nets.depth_completion",
    "DepthNetConfig": "neslam.nets.depth_completion",
    "gaussian_nll": "neslam.nets.depth_completion",
    "NLSPN": "neslam.nets.nlspn",
    "ACSPF": "neslam.nets.acspf",
    "LearnedDepthPrior": "neslam.nets.depth_prior",
    "KeypointNet": "neslam.nets.keypoint_net",
    "KeypointNetConfig": "neslam.nets.keypoint_net",
    "keypoint_pixel_selector": "neslam.nets.keypoint_net",
    "KeypointRefiner": "neslam.nets.keypoint_refiner",
    "field_render_fn": "neslam.nets.keypoint_refiner",
    "textured_plane_renderer": "neslam.nets.keypoint_refiner",
    "keypoint_icp_loss": "neslam.nets.keypoint_matching",
    "keypoint_icp_pairs": "neslam.nets.keypoint_matching",
    "mutual_nn_match": "neslam.nets.keypoint_matching",
    "homographic_adaptation": "neslam.nets.homographies",
    "sample_homography": "neslam.nets.homographies",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'neslam.nets' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
