"""report.html: written at the end of a run, self-contained, and rendered by a real browser."""

import json
import re
import shutil
import subprocess

import numpy as np
import pytest

from neslam.cli import main


@pytest.fixture(scope="module")
def reported_run(tiny_room, fast_overrides, tmp_path_factory):
    run = tmp_path_factory.mktemp("report") / "run"
    sets = [x for s in fast_overrides for x in ("--set", s)]
    assert main(["-q", "run", str(tiny_room), "--out", str(run), *sets,
                 "--set", "output.report=true"]) == 0
    return run


def test_the_report_is_one_offline_file_with_every_part(reported_run):
    page = (reported_run / "report.html").read_text()
    # nothing to fetch: no http(s) source, every image inline
    assert not re.search(r'(src|href)="https?:', page)
    assert page.count('src="data:image/png;base64,') >= 2 + 4  # 2 plots, >= 4 frame images
    for part in ("Metrics", "Trajectory", "Renders from the map", "Mesh", "ATE over time",
                 "render: uncertainty", "render: depth", "input colour"):
        assert part in page, part
    assert json.loads((reported_run / "metrics.json").read_text())["status"] in page
    assert (reported_run / "plots" / "trajectory.png").is_file()
    assert (reported_run / "plots" / "errors.png").is_file()
    mesh = json.loads(re.search(r"const MESH = (\{.*?\});", page).group(1))
    assert mesh["n_faces"] > 0


def test_a_run_without_ground_truth_says_so(reported_run, tmp_path):
    from neslam.slam.report import write_report

    data = tmp_path / "data"
    shutil.copytree(json.loads((reported_run / "run.json").read_text())["dataset"]["root"],
                    data)
    (data / "groundtruth.txt").unlink()
    run = tmp_path / "run"
    shutil.copytree(reported_run, run)
    info = json.loads((run / "run.json").read_text())
    info["dataset"]["root"] = str(data)
    (run / "run.json").write_text(json.dumps(info))
    page = write_report(run).read_text()
    assert "no ground-truth poses" in page
    assert "Estimated camera path" in page and "render: colour" in page and "const MESH = {" in page


def test_eval_traj_plot_writes_a_png(reported_run, tmp_path):
    import cv2

    info = json.loads((reported_run / "run.json").read_text())
    gt = f"{info['dataset']['root']}/groundtruth.txt"
    assert main(["eval", "traj", gt, str(reported_run / "trajectory.txt"),
                 "--plot", str(tmp_path / "p.png")]) == 0
    img = cv2.imread(str(tmp_path / "p.png"))
    assert img is not None and img.shape[0] > 400 and img.std() > 10


def test_headless_chromium_renders_the_report(reported_run, tmp_path, chromium):
    import cv2

    browser = chromium
    flags = [browser, "--headless=new", "--no-sandbox", "--disable-gpu",
             "--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--window-size=1200,3200"]
    url = (reported_run / "report.html").resolve().as_uri()
    dom = subprocess.run(flags + ["--dump-dom", url], capture_output=True, text=True,
                         timeout=120).stdout
    body = re.search(r"<body[^>]*>", dom).group(0)
    # the page's script ran: both plots are there and the WebGL viewer drew the mesh
    assert 'data-mesh="drawn"' in body and 'data-plots="2"' in body, body
    shot = tmp_path / "shot.png"
    subprocess.run(flags + [f"--screenshot={shot}", url], capture_output=True, timeout=120)
    img = cv2.imread(str(shot))
    assert img is not None and img.shape[:2] == (3200, 1200)
    # the page is not blank: plots and frames put many colours on it
    assert len(np.unique(img.reshape(-1, 3)[::7], axis=0)) > 500
