"""``neslam eval traj`` / ``neslam eval mesh`` end to end on temporary files."""

import argparse
import json

import numpy as np
import pytest
import trimesh

from neslam.cli import main as neslam_main
from neslam.data.trajectory import write_tum_trajectory
from neslam.errors import ConfigError, DataError
from neslam.eval import cli as eval_cli
from neslam.eval.trajectory import evaluate_trajectory


def run(argv):
    parser = argparse.ArgumentParser()
    eval_cli.add_arguments(parser)
    return eval_cli.main(parser.parse_args(argv))


@pytest.fixture
def trajs(tmp_path):
    n = 90
    t = 100.0 + np.arange(n) / 30.0
    gt = np.tile(np.eye(4), (n, 1, 1))
    a = np.linspace(0, 3, n)
    gt[:, :3, 3] = np.stack([np.cos(a), np.sin(a), 0.1 * a], axis=1)
    est = gt.copy()
    est[:, :3, 3] += np.random.default_rng(0).normal(scale=0.01, size=(n, 3))
    write_tum_trajectory(tmp_path / "gt.txt", t, gt)
    write_tum_trajectory(tmp_path / "est.txt", t + 0.003, est)
    return tmp_path / "gt.txt", tmp_path / "est.txt", (t, gt, t + 0.003, est)


def test_traj_table_and_json(trajs, tmp_path, capsys):
    gt_f, est_f, (t, gt, t_est, est) = trajs
    out = tmp_path / "res" / "traj.json"
    assert run(["traj", str(gt_f), str(est_f), "--json", str(out), "--max-dt", "0.01"]) == 0
    text = capsys.readouterr().out
    assert "ATE (m)" in text and "RPE" in text and "static-camera" in text
    res = json.loads(out.read_text())
    ref = evaluate_trajectory(t, gt, t_est, est, max_dt=0.01)
    assert res["n_matched"] == 90
    # files round values to 9 decimals; the metrics must agree to that level
    assert res["ate"]["rmse"] == pytest.approx(ref["ate"]["rmse"], abs=1e-8)
    assert res["rpe"]["trans_rmse"] == pytest.approx(ref["rpe"]["trans_rmse"], abs=1e-8)
    assert f"{res['ate']['rmse']:.6f}" in text
    assert not list(out.parent.glob("*.tmp"))


def test_traj_through_neslam_command(trajs, tmp_path, capsys):
    gt_f, est_f, _ = trajs
    out = tmp_path / "traj.json"
    rc = neslam_main(["eval", "traj", str(gt_f), str(est_f), "--align", "sim3", "--json",
                      str(out)])
    assert rc == 0
    assert json.loads(out.read_text())["align"] == "sim3"


def test_traj_errors_name_file_and_line_and_write_nothing(trajs, tmp_path, capsys):
    gt_f, est_f, _ = trajs
    bad = tmp_path / "bad.txt"
    lines = est_f.read_text().splitlines()
    lines[2] = "100.1 1 2 3 0 0 0"  # 7 values
    bad.write_text("\n".join(lines) + "\n")
    out = tmp_path / "never.json"
    rc = neslam_main(["eval", "traj", str(gt_f), str(bad), "--json", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and f"{bad}:3" in err
    assert not out.exists()
    with pytest.raises(DataError, match="not found"):
        run(["traj", str(gt_f), str(tmp_path / "nope.txt")])
    far = tmp_path / "far.txt"
    far.write_text("".join(f"{5000 + i} 0 0 0 0 0 0 1\n" for i in range(5)))
    with pytest.raises(DataError, match="far.txt"):
        run(["traj", str(gt_f), str(far), "--json", str(out)])
    with pytest.raises(ConfigError, match="--max-dt"):
        run(["traj", str(gt_f), str(est_f), "--max-dt", "-1"])
    assert not out.exists()


@pytest.fixture
def meshes(tmp_path):
    gt = trimesh.creation.box(extents=(1, 1, 1))
    rec = trimesh.creation.box(extents=(1.02, 1.02, 1.02))
    gt.export(tmp_path / "gt.ply")
    rec.export(tmp_path / "rec.ply")
    return tmp_path / "gt.ply", tmp_path / "rec.ply"


def test_mesh_table_and_json(meshes, tmp_path, capsys):
    gt_f, rec_f = meshes
    out = tmp_path / "mesh.json"
    assert run(["mesh", str(gt_f), str(rec_f), "--n-points", "50000", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["accuracy_cm"] == pytest.approx(1.0, abs=0.2)
    assert res["completion_ratio"] == pytest.approx(100.0)
    assert "accuracy" in capsys.readouterr().out


def test_mesh_errors(meshes, tmp_path, capsys):
    gt_f, _ = meshes
    out = tmp_path / "mesh.json"
    rc = neslam_main(["eval", "mesh", str(gt_f), str(tmp_path / "gone.ply"), "--json",
                      str(out)])
    assert rc == 2 and "gone.ply" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="--n-points"):
        run(["mesh", str(gt_f), str(gt_f), "--n-points", "0"])
    assert not out.exists()
