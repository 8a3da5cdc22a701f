"""The web viewer (viser): a finished run in headless Chromium, the live hook, busy ports."""

import re
import socket
import subprocess

import numpy as np
import pytest

pytest.importorskip("viser", reason="the viewer extra: pip install 'neslam[viewer]'")

from neslam.cli import main  # noqa: E402
from neslam.slam.viewer import RunViewer, keyframe_points, view_run  # noqa: E402


@pytest.fixture(scope="module")
def finished_run(tiny_room, fast_overrides, tmp_path_factory):
    run = tmp_path_factory.mktemp("view") / "run"
    sets = [x for s in fast_overrides for x in ("--set", s)]
    assert main(["-q", "run", str(tiny_room), "--out", str(run), *sets]) == 0
    return run


def test_keyframe_points_land_on_the_depth_they_came_from():
    from neslam.geometry import Intrinsics

    cam = Intrinsics(30.0, 30.0, 15.5, 11.5, 32, 24)
    depth = np.full((24, 32), 2.0, np.float32)
    depth[:, :8] = 0.0
    color = np.full((24, 32, 3), 0.5, np.float32)
    T = np.eye(4)
    T[:3, 3] = [1.0, -2.0, 0.5]
    pts, rgb = keyframe_points(T, depth, color, cam, step=2)
    assert len(pts) == (12 * 12) and rgb.dtype == np.uint8 and (rgb == 127).all()
    np.testing.assert_allclose(pts[:, 2], 2.5, atol=1e-5)  # depth 2 m, camera 0.5 m up z
    assert pts[:, 0].min() > 1.0 + (8 - 15.5) / 30 * 2 - 1e-4  # no point from the empty band


def test_a_busy_port_gives_the_next_free_one():
    from neslam.geometry import Intrinsics

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        busy = s.getsockname()[1]
        view = RunViewer(Intrinsics(30.0, 30.0, 15.5, 11.5, 32, 24), port=busy)
        try:
            port = int(view.url.rsplit(":", 1)[1])
            assert port != busy and view.url.startswith("http://127.0.0.1:")
        finally:
            view.close()


FLAGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
         "--use-angle=swiftshader", "--window-size=900,700", "--virtual-time-budget=15000"]


def scene_parts(browser, url) -> set:
    """The top-level scene nodes the page at ``url`` lists once its client has connected (an
    empty scene's page lists none of them outside its scripts)."""
    dom = subprocess.run([browser, *FLAGS, "--dump-dom", url], capture_output=True, text=True,
                         timeout=120).stdout
    page = re.sub(r"<script.*?</script>", "", dom, flags=re.S)
    return set(re.findall(r">/</span>(\w+)</div>", page))


def test_headless_chromium_shows_a_finished_run(finished_run, tmp_path, chromium):
    import cv2

    browser = chromium
    view = view_run(finished_run, port=8190)
    try:
        assert len(view._keyframes) >= 2
        flags = [browser, *FLAGS]
        # the client connected and received the scene: its tree lists the run's parts
        assert {"path", "keyframes", "map"} <= scene_parts(browser, view.url)
        shot = tmp_path / "shot.png"
        subprocess.run(flags + [f"--screenshot={shot}", view.url], capture_output=True,
                       timeout=120)
        img = cv2.imread(str(shot))
        assert img is not None and img.shape[:2] == (700, 900)
        # the point map carries the frames' colours into the canvas (an empty scene is white
        # with a grid: a few dozen colours)
        centre = img[150:550, 150:600].reshape(-1, 3)
        assert len(np.unique(centre // 8, axis=0)) > 150
    finally:
        view.close()


def test_the_live_viewer_sees_every_keyframe_and_changes_nothing(tiny_room, fast_overrides,
                                                                tmp_path, chromium_path):
    from neslam.data import open_dataset
    from neslam.slam import NeSLAM
    from neslam.slam.config import load_config
    from neslam.slam.viewer import LiveViewer

    ds = open_dataset(tiny_room)
    cfg = load_config(None, list(fast_overrides) + ["output.mesh=false"])
    plain = NeSLAM(load_config(None, list(fast_overrides) + ["output.mesh=false"]))
    plain.run(ds, tmp_path / "plain")
    watched = NeSLAM(cfg)
    watched.viewer = LiveViewer(ds.intrinsics, port=8230, gt=ds.gt_poses())
    try:
        watched.run(ds, tmp_path / "watched")
        assert watched.viewer is not None  # it never failed
        assert watched.viewer.view._keyframes == {kf.index for kf in watched.state.keyframes}
        assert watched.viewer.view._path_len == len(ds)
        if chromium_path is not None:  # the live scene as a browser sees it at the run's end
            parts = scene_parts(chromium_path, watched.viewer.view.url)
            assert {"path", "keyframes", "map", "current"} <= parts, parts
    finally:
        watched.viewer.view.close()
    a = (tmp_path / "plain" / "trajectory.txt").read_text()
    b = (tmp_path / "watched" / "trajectory.txt").read_text()
    assert a == b


def test_view_of_a_folder_without_a_run_is_one_clear_line(tmp_path, capsys):
    assert main(["view", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "run folder not found" in err[0] and "nothing" in err[0]


def test_a_viewer_without_viser_says_how_to_get_it(monkeypatch):
    import sys

    from neslam.errors import ConfigError
    from neslam.geometry import Intrinsics

    monkeypatch.setitem(sys.modules, "viser", None)
    with pytest.raises(ConfigError, match=r"pip install 'neslam\[viewer\]'"):
        RunViewer(Intrinsics(30.0, 30.0, 15.5, 11.5, 32, 24))
