"""``neslam.SLAM``: the system fed one frame at a time (frames in memory, a live camera).

    slam = neslam.SLAM("tum", intrinsics)           # a preset name, a YAML path or a config
    for color, depth, t in camera:
        pose = slam.track(color, depth, t)          # (4, 4) camera-to-world
    slam.refine_map()                               # the last pass over all keyframes
    mesh = slam.mesh()
    view = slam.render(pose)                        # colour, depth, uncertainty
    slam.save("runs/live")                          # trajectory, mesh, config, checkpoint
    slam.close()

It runs the same per-frame step as ``neslam run`` (``NeSLAM._step``): on the same frames, with
the same seed and config, it gives the same trajectory bit for bit (tested). Frames must be
undistorted and of the intrinsics' size; ``intrinsics`` is a
:class:`~neslam.geometry.Intrinsics` (pinhole, OpenCV camera frame).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from neslam.data.frame import RGBDFrame
from neslam.errors import ConfigError, DataError, ShapeError
from neslam.geometry.camera import Intrinsics
from neslam.slam.config import SLAMConfig, load_config
from neslam.slam.system import NeSLAM


def _config(config) -> SLAMConfig:
    from neslam.resources import config_path
    from neslam.slam.config import DATASET_KINDS

    kinds = [k for k in DATASET_KINDS if k != "auto"]
    if isinstance(config, SLAMConfig):
        cfg = config
    elif isinstance(config, (str, Path)) and str(config) in kinds:
        cfg = load_config(config_path("slam", f"{config}.yaml"))
    elif isinstance(config, (str, Path)):
        cfg = load_config(config)
    else:
        raise ConfigError("config", f"expected a preset name {kinds}, a YAML path "
                                    f"or a SLAMConfig, got {type(config).__name__}")
    if cfg.dataset == "auto":
        raise ConfigError("dataset", "a stream has no dataset to detect its kind from: give a "
                                     "preset (e.g. SLAM('tum', K)) or set dataset")
    return cfg


class SLAM:
    """Neural SLAM on frames handed over one at a time (see the module docstring).

    Args:
        config: a preset name (``"tum"``, ``"replica"``, ``"scannet"``, ``"synthetic"``), a
            YAML file or a :class:`SLAMConfig`.
        intrinsics: the camera of every frame.
        device: overrides the config's device.
        depth_scale: raw depth units per metre for integer depth images (TUM: 5000).
    """

    def __init__(self, config, intrinsics: Intrinsics, device: str | None = None,
                 depth_scale: float = 5000.0):
        if not isinstance(intrinsics, Intrinsics):
            raise ShapeError(f"intrinsics must be neslam.geometry.Intrinsics, got "
                             f"{type(intrinsics).__name__}")
        if not depth_scale > 0:
            raise ConfigError("depth_scale", f"must be > 0, got {depth_scale}")
        self.intrinsics = intrinsics.without_distortion()
        self.depth_scale = float(depth_scale)
        self.engine = NeSLAM(_config(config), device=device)
        e = self.engine
        if e.cfg.threads:
            torch.set_num_threads(e.cfg.threads)
        torch.manual_seed(e.cfg.seed)
        e._init_run_state()
        e._dataset = {"root": None, "type": "stream"}
        e._next_frame = 0
        e._open_loop()
        self._closed = False

    @property
    def cfg(self) -> SLAMConfig:
        return self.engine.cfg

    @property
    def poses(self) -> np.ndarray:
        """``(N, 4, 4)`` camera-to-world poses of the frames so far (bundle adjustment's
        refinements included once taken up)."""
        return self.engine.state.pose_array().copy()

    def _frame(self, color, depth, timestamp, pose) -> RGBDFrame:
        H, W = self.intrinsics.height, self.intrinsics.width
        color, depth = np.asarray(color), np.asarray(depth)
        if color.shape != (H, W, 3):
            raise ShapeError(f"color must be (H, W, 3) = {(H, W, 3)} RGB, got {color.shape}")
        if depth.shape != (H, W):
            raise ShapeError(f"depth must be (H, W) = {(H, W)}, got {depth.shape}")
        if color.dtype == np.uint8:
            color = color.astype(np.float32) / 255.0
        elif np.issubdtype(color.dtype, np.floating):
            color = np.clip(color.astype(np.float32), 0.0, 1.0)
        else:
            raise ShapeError(f"color must be uint8 or float in [0, 1], got {color.dtype}")
        if np.issubdtype(depth.dtype, np.integer):
            depth = depth.astype(np.float32) / np.float32(self.depth_scale)
        elif np.issubdtype(depth.dtype, np.floating):
            depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0).astype(np.float32)
        else:
            raise ShapeError(f"depth must be integer units or float metres, got {depth.dtype}")
        if pose is not None:
            pose = np.asarray(pose, dtype=np.float64)
            if pose.shape != (4, 4) or not np.isfinite(pose).all():
                raise ShapeError(f"pose must be a finite (4, 4) matrix, got {pose.shape}")
        st = self.engine.state
        if timestamp is None:
            timestamp = st.stamps[-1] + 1 / 30 if st.stamps else 0.0
        timestamp = float(timestamp)
        if not np.isfinite(timestamp) or (st.stamps and timestamp <= st.stamps[-1]):
            raise DataError(f"timestamp {timestamp} is not after the last one "
                            f"({st.stamps[-1] if st.stamps else None})")
        return RGBDFrame(color=np.ascontiguousarray(color), depth=np.ascontiguousarray(depth),
                         intrinsics=self.intrinsics, pose=pose, timestamp=timestamp,
                         index=self.engine._next_frame)

    def track(self, color, depth, timestamp: float | None = None, pose=None) -> np.ndarray:
        """Track one frame (and map it when its turn comes); returns its ``(4, 4)``
        camera-to-world pose.

        Args:
            color: ``(H, W, 3)`` RGB, uint8 or float in [0, 1].
            depth: ``(H, W)`` metres (float; 0 / NaN = none) or integer raw units.
            timestamp: seconds, increasing (default: 30 Hz from 0).
            pose: a known ``(4, 4)`` pose of the first frame anchors the map in that frame
                (as ``neslam run`` does with ground truth); later poses are not used.
        """
        if self._closed:
            raise RuntimeError("this SLAM is closed")
        e = self.engine
        frame = self._frame(color, depth, timestamp, pose)
        e._step(frame.index, frame)
        return e.state.poses[-1].numpy().copy()

    def _settled(self) -> None:
        """The mapper idle, so that the map holds still. Mid-stream, refined keyframe poses
        are left for the schedule to take up (a query never changes what tracking does
        next); after :meth:`close` all of them are taken up."""
        e = self.engine
        if self.cfg.mode == "parallel":
            if self._closed:
                e._take_up_refined(None)
            else:
                e._wait_for_mapper()
        e._apply_refined()
        if e.field is None:
            raise DataError("no frame has been tracked yet: nothing is mapped")

    def refine_map(self, iters: int | None = None) -> None:
        """The pass over every keyframe that ``neslam run`` makes after its last frame
        (``mapping.final_*``; ``iters``, a number of iterations, overrides the
        ``mapping.final_iters`` per keyframe): call it when the recording ends, before
        :meth:`mesh`, :meth:`render` or :meth:`save`."""
        if iters is not None and int(iters) < 0:
            raise ConfigError("iters", f"must be >= 0, got {iters}")
        self._settled()
        self.engine._final_mapping(iters)

    def mesh(self, voxel: float | None = None):
        """The map's mesh (a ``trimesh.Trimesh``, world frame, vertex colours)."""
        from neslam.slam.mesh import mesh_from_config

        self._settled()
        st = self.engine.state
        return mesh_from_config(self.engine.field, st.keyframes, self.cfg, voxel, state=st)

    def render(self, pose, step: int = 1) -> dict:
        """Colour ``(H, W, 3)``, depth and uncertainty ``(H, W)`` (numpy) of the map alone,
        seen from camera-to-world ``pose (4, 4)`` on every ``step``-th pixel."""
        from neslam.slam.outputs import render_unguided

        self._settled()
        img = render_unguided(self.engine.field, np.asarray(pose), self.intrinsics.subsample(step),
                              self.cfg)
        return {k: img[k].cpu().numpy() for k in ("color", "depth", "std")}

    def save(self, out_dir: str | Path, overwrite: bool = False) -> Path:
        """A run folder of what ran so far: config.yaml, trajectory.txt, mesh.ply and
        checkpoint.pt (for ``neslam render`` / ``neslam mesh``)."""
        from neslam.slam.outputs import RunFolder, prepare_folder

        self._settled()
        e = self.engine
        root = prepare_folder(out_dir, overwrite=overwrite)
        out = e.out = RunFolder(root)
        try:
            out.write_config(self.cfg)
            e._write_trajectory()
            out.write_mesh(self.mesh())
            e._checkpoint()
            out.write_status(status="saved", frames_done=len(e.state.poses),
                             saved=time.strftime("%Y-%m-%dT%H:%M:%S"))
        finally:
            e.out = None
        return root

    def close(self) -> None:
        """Let the mapper finish its queued jobs and stop it (the map stays usable)."""
        if not self._closed:
            self.engine._close_loop()
            self._closed = True

    def __enter__(self) -> SLAM:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
