"""`neslam run` sizes the frames: --resolution, else the preset's (TUM 320x240), else native."""

from neslam.slam.cli import open_run


def test_tum_preset_runs_at_its_resolution(tum_root):
    ds, kind, path, cfg = open_run(tum_root, None, max_frames=2)
    assert kind == "tum" and cfg.resolution == "320x240"
    assert (ds.intrinsics.width, ds.intrinsics.height) == (320, 240)
    assert ds[0].depth.shape == (240, 320) and ds[0].color.shape == (240, 320, 3)
    native = open_run(tum_root, None, max_frames=2, overrides=["resolution="])[0]
    assert (native.intrinsics.width, native.intrinsics.height) == (640, 480)
    given = open_run(tum_root, (160, 120), max_frames=2)[0]  # --resolution wins
    assert given[0].depth.shape == (120, 160)


def test_a_preset_without_a_resolution_keeps_the_frames_size(tiny_room):
    ds, kind, _, cfg = open_run(tiny_room, None, max_frames=2)
    assert kind == "synthetic" and cfg.resolution == ""
    assert ds[0].depth.shape == (60, 80)
