"""The run folder: its policy, its status file and the trajectory written frame by frame."""

import json

import numpy as np
import pytest
import torch

from neslam.data.trajectory import read_tum_trajectory, write_tum_trajectory
from neslam.errors import DataError, OutputError
from neslam.geometry import se3_exp
from neslam.slam.outputs import RunFolder, prepare_folder


def _poses(n):
    xi = torch.linspace(0, 0.3, 6 * n, dtype=torch.float64).reshape(n, 6)
    return se3_exp(xi).numpy()


def test_appended_trajectory_is_the_atomic_writers_text(tmp_path):
    stamps, poses = np.arange(5) * 0.033 + 1e9, _poses(5)
    out = RunFolder(tmp_path / "run")
    out.begin_trajectory(stamps[:2], poses[:2])  # a resumed run: the poses so far first
    for t, T in zip(stamps[2:], poses[2:]):
        out.append_pose(t, T)
    out.close_trajectory()
    write_tum_trajectory(tmp_path / "ref.txt", stamps, poses)
    assert out.trajectory_path.read_text() == (tmp_path / "ref.txt").read_text()
    s, p = read_tum_trajectory(out.trajectory_path)
    np.testing.assert_allclose(p, poses, atol=1e-8)
    out.begin_trajectory(stamps[:0], poses[:0])
    bad = poses[0].copy()
    bad[0, 0] = np.nan
    with pytest.raises(DataError, match="trajectory.txt"):
        out.append_pose(2e9, bad)
    out.close_trajectory()


def test_status_file_merges_and_names_a_corrupt_one(tmp_path):
    out = RunFolder(tmp_path / "run")
    assert out.read_status() == {}
    out.write_status(status="running", frames=10)
    info = out.write_status(frames_done=4)
    assert info["status"] == "running" and info["frames"] == 10 and info["frames_done"] == 4
    assert json.loads(out.run_path.read_text())["frames_done"] == 4
    out.run_path.write_text("{not json")
    with pytest.raises(OutputError, match="run.json"):
        out.read_status()


def test_folder_policy_paths(tmp_path):
    assert prepare_folder(tmp_path / "new").is_dir()
    (tmp_path / "empty").mkdir()
    prepare_folder(tmp_path / "empty")  # an empty folder is fine
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError, match="is a file"):
        prepare_folder(tmp_path / "file")
    with pytest.raises(OutputError, match="cannot write"):
        prepare_folder(tmp_path / "file" / "run")
    with pytest.raises(OutputError, match="no run.json"):
        prepare_folder(tmp_path / "empty", resume=True)
    # --overwrite clears a run folder, and a link inside it is removed, not followed
    run, keep = tmp_path / "run", tmp_path / "keep"
    keep.mkdir()
    (keep / "precious.txt").write_text("mine")
    (run / "renders").mkdir(parents=True)
    (run / "config.yaml").write_text("seed: 0\n")
    (run / "renders" / "a.png").write_bytes(b"x")
    (run / "link").symlink_to(keep, target_is_directory=True)
    with pytest.raises(OutputError, match="not empty"):
        prepare_folder(run)
    prepare_folder(run, overwrite=True)
    assert list(run.iterdir()) == [] and (keep / "precious.txt").read_text() == "mine"
