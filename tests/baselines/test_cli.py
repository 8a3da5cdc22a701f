"""``neslam baseline`` and ``neslam bench`` from the command line."""

import json

from neslam.cli import main
from neslam.data.trajectory import read_tum_trajectory


def test_baseline_odometry_cli(synth_small, tmp_path, capsys):
    out = tmp_path / "odo"
    rc = main(["baseline", "odometry", str(synth_small), "--out", str(out), "--quiet",
               "--max-frames", "10", "--set", "mode=keyframe"])
    assert rc == 0
    stamps, poses = read_tum_trajectory(out / "trajectory.txt")
    assert len(poses) == 10
    stats = json.loads((out / "stats.json").read_text())
    assert stats["frames_lost"] == 0 and stats["ate_rmse_cm"] < 2.0
    assert "ATE RMSE" in capsys.readouterr().out


def test_baseline_bad_option_is_an_error_before_writing(synth_small, tmp_path, capsys):
    out = tmp_path / "x"
    rc = main(["baseline", "orb", str(synth_small), "--out", str(out), "--set", "ratio=3"])
    assert rc == 2
    assert "orb.ratio" in capsys.readouterr().err
    assert not out.exists()
    rc = main(["baseline", "orb", str(synth_small), "--out", str(out), "--set", "colour=red"])
    assert rc == 2 and "colour" in capsys.readouterr().err


def test_baseline_missing_folder(tmp_path, capsys):
    rc = main(["baseline", "orb", str(tmp_path / "nope"), "--out", str(tmp_path / "o")])
    assert rc == 2
    assert "nope" in capsys.readouterr().err


def test_bench_cli_unknown_method(tmp_path, capsys):
    rc = main(["bench", "--out", str(tmp_path / "b"), "--methods", "slam9000"])
    assert rc == 2
    assert "slam9000" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_tsdf_cli_at_a_tracker_trajectory(synth_small, tmp_path):
    odo = tmp_path / "odo"
    assert main(["baseline", "odometry", str(synth_small), "--out", str(odo), "--quiet",
                 "--max-frames", "8"]) == 0
    out = tmp_path / "tsdf"
    assert main(["baseline", "tsdf", str(synth_small), "--out", str(out), "--quiet",
                 "--max-frames", "8", "--poses", str(odo / "trajectory.txt"),
                 "--set", "voxel_size=0.05"]) == 0
    stats = json.loads((out / "stats.json").read_text())
    assert (out / "mesh.ply").stat().st_size > 1000
    # anchored on the first GT pose, the map lands on the GT room
    assert stats["acc_cm"] < 8.0 and stats["comp_ratio"] > 50.0
