"""A live Intel RealSense camera as a source of :class:`RGBDFrame` (``neslam run
realsense://[SERIAL]``; needs ``pip install 'neslam[realsense]'``).

Depth is aligned to the colour camera by the SDK (``rs.align``), so every frame carries the
colour camera's intrinsics, as the dataset loaders' frames do. The source is an iterator over
a live stream: no random access and no known length, which is what :class:`neslam.SLAM`
takes.
"""

from __future__ import annotations

import numpy as np

from neslam.data.frame import RGBDFrame
from neslam.errors import DataError
from neslam.geometry.camera import Intrinsics

SCHEME = "realsense://"


def _rs():
    try:
        import pyrealsense2 as rs
    except ImportError as e:  # one clear line, not a traceback
        raise DataError("a RealSense source needs the SDK: pip install 'neslam[realsense]'",
                        SCHEME) from e
    return rs


def is_realsense(spec) -> bool:
    return isinstance(spec, str) and spec.startswith(SCHEME)


def intrinsics_of(profile) -> Intrinsics:
    """Pinhole :class:`Intrinsics` of an ``rs.video_stream_profile``. The frames are used as
    the SDK delivers them, so its distortion coefficients (zero on D400 colour streams) are
    not applied."""
    i = profile.get_intrinsics()
    return Intrinsics(float(i.fx), float(i.fy), float(i.ppx), float(i.ppy), int(i.width),
                      int(i.height))


class RealSenseSource:
    """Frames from a RealSense stream. ``wait(timeout_ms)`` returns the next
    ``rs.composite_frame`` (colour + depth, aligned here), or a ``(colour, depth)`` pair of
    SDK frames already on the same pixels; ``depth_scale`` is metres per depth unit;
    ``max_frames`` ends the stream. :meth:`open` starts a camera; the tests feed frames of an
    SDK software device."""

    def __init__(self, wait, depth_scale: float, intrinsics: Intrinsics, stop=None,
                 max_frames: int | None = None, timeout_ms: int = 5000):
        rs = _rs()
        self._wait, self._stop = wait, stop
        self.depth_scale = float(depth_scale)
        self.intrinsics = intrinsics
        self.max_frames = max_frames
        self.timeout_ms = int(timeout_ms)
        self._align = rs.align(rs.stream.color)
        self._count = 0

    @classmethod
    def open(cls, spec: str = SCHEME, width: int = 640, height: int = 480, fps: int = 30,
             max_frames: int | None = None) -> RealSenseSource:
        """Start the camera named by ``realsense://[SERIAL]`` (the first one without a
        serial); a clear :class:`DataError` where there is none."""
        rs = _rs()
        serial = spec[len(SCHEME):].strip("/") if is_realsense(spec) else ""
        devices = rs.context().query_devices()
        if len(devices) == 0:
            raise DataError("no RealSense camera is attached", spec)
        cfg = rs.config()
        if serial:
            cfg.enable_device(serial)
        cfg.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
        cfg.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
        pipe = rs.pipeline()
        try:
            profile = pipe.start(cfg)
        except RuntimeError as e:
            raise DataError(f"cannot start the RealSense stream ({e})", spec) from e
        scale = profile.get_device().first_depth_sensor().get_depth_scale()
        color = profile.get_stream(rs.stream.color).as_video_stream_profile()
        return cls(pipe.wait_for_frames, scale, intrinsics_of(color), pipe.stop, max_frames)

    def __iter__(self):
        try:
            while self.max_frames is None or self._count < self.max_frames:
                yield self.next_frame()
        finally:
            self.close()

    def next_frame(self) -> RGBDFrame:
        """The next frame: float RGB in [0, 1], depth in metres on the colour camera's
        pixels, the camera's timestamp in seconds."""
        for _ in range(10):  # a set may arrive before its partner stream: wait for a pair
            try:
                frames = self._wait(self.timeout_ms)
            except RuntimeError as e:
                raise DataError(f"no frame from the RealSense stream within "
                                f"{self.timeout_ms} ms ({e})", SCHEME) from e
            if isinstance(frames, tuple):  # (colour, depth) already on the colour pixels
                c, d = frames
            else:
                if not (frames.get_color_frame() and frames.get_depth_frame()):
                    continue
                frames = self._align.process(frames)
                c, d = frames.get_color_frame(), frames.get_depth_frame()
            if c and d:
                break
        else:
            raise DataError("the RealSense stream gives no colour + depth pair", SCHEME)
        color = np.asanyarray(c.get_data()).astype(np.float32) / 255.0
        depth = np.asanyarray(d.get_data()).astype(np.float32) * self.depth_scale
        H, W = self.intrinsics.height, self.intrinsics.width
        if color.shape != (H, W, 3) or depth.shape != (H, W):
            raise DataError(f"RealSense frame is colour {color.shape}, depth {depth.shape}; "
                            f"expected {(H, W)}", SCHEME)
        frame = RGBDFrame(color=color, depth=depth, intrinsics=self.intrinsics,
                          timestamp=float(c.get_timestamp()) / 1000.0, index=self._count)
        self._count += 1
        return frame

    def close(self) -> None:
        if self._stop is not None:
            stop, self._stop = self._stop, None
            try:
                stop()
            except RuntimeError:
                pass
