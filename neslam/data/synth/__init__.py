"""Deterministic synthetic indoor RGB-D scenes with ground-truth poses, depth and mesh.

Split by role: :mod:`.scene` (room + furniture mesh), :mod:`.textures`, :mod:`.render`
(ray casting + shading), :mod:`.noise` (depth sensor model), :mod:`.camera_path`,
:mod:`.writer` (TUM-layout output) and :mod:`.generator` (the ``generate`` entry point).
"""

from neslam.data.synth.camera_path import camera_path, look_at
from neslam.data.synth.generator import generate
from neslam.data.synth.noise import (
           NOISE_PRESETS,
           NoiseParams,
           add_depth_noise,
           kinect_std,
           noise_params,
)
from neslam.data.synth.render import Renderer, make_intersector, render_frame
from neslam.data.synth.scene import Scene, build_room

__all__ = ["NOISE_PRESETS", "NoiseParams", "Renderer", "Scene", "add_depth_noise", "build_room",
           "camera_path", "generate", "kinect_std", "look_at", "make_intersector",
           "noise_params", "render_frame"]
