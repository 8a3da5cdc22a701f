"""The live RealSense source, fed by the SDK's software device (no camera attached)."""

import sys

import numpy as np
import pytest

rs = pytest.importorskip("pyrealsense2", reason="the realsense extra: pip install "
                                                "'neslam[realsense]'")

from neslam.cli import main  # noqa: E402
from neslam.data.realsense import RealSenseSource, intrinsics_of  # noqa: E402
from neslam.errors import DataError  # noqa: E402


class SoftwareCamera:
    """A software device with a depth (z16, 1 mm units) and a colour (rgb8) stream on the same
    pixels; :meth:`wait` pushes the next of ``frames`` and returns the SDK's frames of it."""

    def __init__(self, frames, fx=50.0, fy=50.0):
        H, W = frames[0][1].shape
        self.frames, self.k, self.shape = frames, 0, (H, W)
        self.dev = rs.software_device()
        self.sensors = [self.dev.add_sensor("Depth"), self.dev.add_sensor("Color")]
        self.profiles = []
        for uid, (kind, bpp, fmt) in enumerate([(rs.stream.depth, 2, rs.format.z16),
                                                (rs.stream.color, 3, rs.format.rgb8)]):
            i = rs.intrinsics()
            i.width, i.height, i.fx, i.fy, i.ppx, i.ppy = W, H, fx, fy, (W - 1) / 2, (H - 1) / 2
            i.model, i.coeffs = rs.distortion.none, [0.0] * 5
            v = rs.video_stream()
            v.type, v.index, v.uid, v.width, v.height = kind, 0, uid, W, H
            v.fps, v.bpp, v.fmt, v.intrinsics = 30, bpp, fmt, i
            self.profiles.append(self.sensors[uid].add_video_stream(v))
        self.queues = [rs.frame_queue(4, True), rs.frame_queue(4, True)]
        for s, p, q in zip(self.sensors, self.profiles, self.queues):
            s.open(p)
            s.start(q)

    @property
    def color_profile(self):
        return self.profiles[1].as_video_stream_profile()

    def wait(self, timeout_ms):
        color, depth_mm, t = self.frames[self.k % len(self.frames)]
        H, W = self.shape
        for s, p, img, bpp in zip(self.sensors, self.profiles, (depth_mm, color), (2, 3)):
            f = rs.software_video_frame()
            f.pixels, f.stride, f.bpp = img.tobytes(), W * bpp, bpp
            f.timestamp, f.domain = t * 1000.0, rs.timestamp_domain.hardware_clock
            f.frame_number, f.profile = self.k, p.as_video_stream_profile()
            s.on_video_frame(f)
        self.k += 1
        return (self.queues[1].wait_for_frame(timeout_ms),
                self.queues[0].wait_for_frame(timeout_ms).as_depth_frame())


def ramp_frames(n, H=24, W=32):
    out = []
    for k in range(n):
        depth = np.full((H, W), 1500 + 10 * k, np.uint16)
        depth[:2] = 0
        color = np.zeros((H, W, 3), np.uint8)
        color[..., 0] = np.arange(W, dtype=np.uint8)[None] * 4
        color[..., 1] = 20 * k
        out.append((color, depth, 2.0 + k / 30))
    return out


def test_frames_come_through_in_metres_and_seconds():
    cam = SoftwareCamera(ramp_frames(3))
    src = RealSenseSource(cam.wait, 0.001, intrinsics_of(cam.color_profile), max_frames=3)
    frames = list(src)
    assert [f.index for f in frames] == [0, 1, 2]
    for k, f in enumerate(frames):
        color, depth, t = cam.frames[k]
        assert f.timestamp == pytest.approx(t, abs=1e-6)
        np.testing.assert_allclose(f.depth, depth * 0.001, atol=1e-6)
        np.testing.assert_allclose(f.color, color / 255.0, atol=1e-6)
    assert src.intrinsics.width == 32 and src.intrinsics.fx == pytest.approx(50.0)
    assert src.intrinsics.cx == pytest.approx(15.5)


def test_no_camera_is_one_clear_line(capsys):
    if len(rs.context().query_devices()):
        pytest.skip("a RealSense camera is attached")
    assert main(["run", "realsense://"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["neslam run: error: realsense://: no RealSense camera is attached"]


def test_no_sdk_is_one_clear_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    with pytest.raises(DataError, match=r"pip install 'neslam\[realsense\]'"):
        RealSenseSource.open("realsense://")


def test_a_live_run_tracks_the_camera_and_saves_its_folder(tiny_room, fast_overrides,
                                                             monkeypatch, tmp_path):
    from neslam.data import open_dataset

    ds = open_dataset(tiny_room)
    # the tiny room's frames through the SDK: uint8 colour, depth in mm
    frames = [((f.color * 255 + 0.5).astype(np.uint8),
               np.round(f.depth * 1000).astype(np.uint16), t)
              for f, t in zip(ds, ds.timestamps())]
    K = ds.intrinsics
    cam = SoftwareCamera(frames, K.fx, K.fy)

    def fake_open(spec, max_frames=None, **kw):
        assert spec == "realsense://123"
        return RealSenseSource(cam.wait, 0.001, intrinsics_of(cam.color_profile),
                               max_frames=max_frames)

    monkeypatch.setattr(RealSenseSource, "open", staticmethod(fake_open))
    sets = [x for s in fast_overrides + ["mode=sequential", "output.eval_views=0"]
            for x in ("--set", s)]
    out = tmp_path / "live"
    assert main(["-q", "run", "realsense://123", "--max-frames", "5", "--out", str(out),
                 *sets]) == 0
    lines = [ln for ln in (out / "trajectory.txt").read_text().splitlines()
             if ln and not ln.startswith("#")]
    assert len(lines) == 5
    stamps = [float(ln.split()[0]) for ln in lines]
    np.testing.assert_allclose(stamps, ds.timestamps()[:5], atol=1e-6)
    assert (out / "config.yaml").is_file()


@pytest.mark.parametrize("flags,field", [(["--mapping-only"], "mapping_only"),
                                         (["--max-frames", "0"], "max_frames")])
def test_live_options_that_cannot_apply_are_refused(flags, field, capsys):
    assert main(["run", "realsense://", *flags]) == 2
    assert field in capsys.readouterr().err
