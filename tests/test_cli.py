"""The ``neslam`` entry point: subcommands are wired and bad input exits 2 with a message."""

import subprocess
import sys

import numpy as np

from neslam.cli import build_parser, main
from neslam.data.trajectory import write_tum_trajectory


def test_all_subcommands_are_offered():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    for name in ("demo", "synth", "eval", "baseline", "bench", "run", "train"):
        assert name in sub.choices, name


def test_eval_traj_end_to_end(tmp_path, capsys):
    t = np.arange(20) / 30.0
    poses = np.tile(np.eye(4), (20, 1, 1))
    poses[:, 0, 3] = np.linspace(0, 1, 20)
    est = poses.copy()
    est[:, 1, 3] += 0.01 * np.sin(np.arange(20))
    write_tum_trajectory(tmp_path / "gt.txt", t, poses)
    write_tum_trajectory(tmp_path / "est.txt", t, est)
    out = tmp_path / "m.json"
    assert main(["eval", "traj", str(tmp_path / "gt.txt"), str(tmp_path / "est.txt"),
                 "--json", str(out)]) == 0
    assert out.is_file() and "rmse" in out.read_text()


def test_bad_input_exits_2_naming_the_file(tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("0.0 1 2 3\n")
    r = subprocess.run([sys.executable, "-m", "neslam.cli", "eval", "traj", str(bad), str(bad)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert "bad.txt:1" in r.stderr
