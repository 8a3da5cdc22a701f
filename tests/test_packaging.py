"""The wheel carries what a checkout has: a wheel install run from outside the repository
applies the dataset's shipped preset."""

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import yaml

from neslam import __version__

REPO = Path(__file__).resolve().parents[1]


def test_wheel_install_outside_the_checkout_applies_the_shipped_preset(tmp_path):
    from neslam.data.synth import generate

    dist = tmp_path / "dist"
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(REPO), "--no-deps",
                    "--no-build-isolation", "-q", "-w", str(dist)], check=True,
                   capture_output=True, cwd=tmp_path)
    (wheel,) = dist.glob("neslam-*.whl")
    assert wheel.name.startswith(f"neslam-{__version__}-")
    names = set(zipfile.ZipFile(wheel).namelist())
    for kind in ("default", "synthetic", "tum", "replica", "scannet"):
        assert f"neslam/configs/slam/{kind}.yaml" in names
    assert "neslam/configs/bench.yaml" in names
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target",
                    str(site), str(wheel)], check=True, capture_output=True, cwd=tmp_path)
    # the wheel's package first on the path; the dependencies from this environment
    env = {**os.environ, "PYTHONPATH": str(site)}
    work = tmp_path / "elsewhere"
    work.mkdir()
    where = subprocess.run([sys.executable, "-c", "import neslam; print(neslam.__file__)"],
                           env=env, cwd=work, capture_output=True, text=True, check=True)
    assert Path(where.stdout.strip()).is_relative_to(site)
    room = generate(work / "room", n_frames=3, width=64, height=48, seed=0, noise="default",
                    photo_dir=None, progress=False)
    out = work / "run"
    fast = ["mapping.first_iters=5", "mapping.iters=2", "tracking.iters=2",
            "output.mesh=false", "output.n_renders=0", "output.eval_views=2",
            "output.mesh_views=0", "threads=1"]
    cmd = [sys.executable, "-m", "neslam.cli", "run", str(room), "--out", str(out)]
    for item in fast:
        cmd += ["--set", item]
    run = subprocess.run(cmd, env=env, cwd=work, capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-2000:]
    assert str(site / "neslam" / "configs" / "slam" / "synthetic.yaml") in run.stdout
    cfg = yaml.safe_load((out / "config.yaml").read_text())
    # what the synthetic preset sets over default.yaml
    assert cfg["dataset"] == "synthetic"
    assert cfg["tracking"]["motion_prior"] == "odometry"
    assert cfg["mapping"]["window"] == 5
