"""TUM trajectory files against evo's reader, plus the errors they must raise."""

import numpy as np
import pytest
from evo.tools import file_interface
from scipy.spatial.transform import Rotation

from neslam.data import read_tum_trajectory, write_tum_trajectory
from neslam.errors import DataError


def random_poses(n, seed=0):
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    T[:, :3, 3] = rng.uniform(-3, 3, (n, 3))
    return T


def test_roundtrip_and_evo_agree(tmp_path):
    stamps = 1305031229.0 + np.arange(7) / 30
    poses = random_poses(7)
    path = tmp_path / "traj.txt"
    write_tum_trajectory(path, stamps, poses)
    t, P = read_tum_trajectory(path)
    np.testing.assert_allclose(t, stamps, atol=1e-6)
    np.testing.assert_allclose(P, poses, atol=1e-8)
    ref = file_interface.read_tum_trajectory_file(str(path))
    np.testing.assert_allclose(np.stack(ref.poses_se3), poses, atol=1e-8)
    np.testing.assert_allclose(ref.timestamps, stamps, atol=1e-6)


def test_reads_real_groundtruth_like_evo(tum_root):
    t, P = read_tum_trajectory(tum_root / "groundtruth.txt")
    ref = file_interface.read_tum_trajectory_file(str(tum_root / "groundtruth.txt"))
    assert len(t) == len(ref.timestamps) > 100
    np.testing.assert_allclose(P, np.stack(ref.poses_se3), atol=1e-6)


@pytest.mark.parametrize("line,match", [
    ("1.0 2 3", "expected 8"), ("1.0 a 0 0 0 0 0 1", "non-numeric"),
    ("1.0 0 0 nan 0 0 0 1", "non-finite"), ("1.0 0 0 0 0 0 0 0", "zero quaternion"),
])
def test_bad_lines_name_file_and_line(tmp_path, line, match):
    path = tmp_path / "gt.txt"
    path.write_text(f"# header\n0.5 0 0 0 0 0 0 1\n{line}\n")
    with pytest.raises(DataError, match=rf"gt.txt:3: {match}"):
        read_tum_trajectory(path)


def test_missing_and_empty(tmp_path):
    with pytest.raises(DataError, match="not found"):
        read_tum_trajectory(tmp_path / "nope.txt")
    (tmp_path / "e.txt").write_text("# only a comment\n")
    with pytest.raises(DataError, match="no poses"):
        read_tum_trajectory(tmp_path / "e.txt")


def test_write_refuses_bad_poses_before_writing(tmp_path):
    poses = random_poses(3)
    poses[1, 0, 0] = np.nan
    path = tmp_path / "out.txt"
    with pytest.raises(DataError, match="pose 1"):
        write_tum_trajectory(path, np.arange(3.0), poses)
    poses = random_poses(3)
    poses[2, :3, :3] *= 2.0  # scaled: not a rigid transform
    with pytest.raises(DataError, match="pose 2"):
        write_tum_trajectory(path, np.arange(3.0), poses)
    with pytest.raises(DataError, match=r"\(N, 4, 4\)"):
        write_tum_trajectory(path, np.arange(2.0), random_poses(3))
    assert list(tmp_path.iterdir()) == []
