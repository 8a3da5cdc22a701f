"""Our ATE / RPE against the real ``evo_ape`` / ``evo_rpe`` command-line tools on the same files."""

import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from neslam.data.trajectory import read_tum_trajectory, write_tum_trajectory
from neslam.eval.trajectory import associate, ate, rpe
from neslam.geometry import make_pose, so3_exp

BIN = Path(sys.executable).parent
MAX_DT = 0.01  # evo's --t_max_diff default, passed explicitly to both sides
TOL = 1e-6
KEYS = ("rmse", "mean", "median", "max")

pytestmark = pytest.mark.skipif(shutil.which("evo_ape", path=str(BIN)) is None,
                                reason="evo is not installed in this environment")


def evo_stats(tmp_path: Path, tool: str, ref: Path, est: Path, *flags: str) -> dict:
    out = tmp_path / f"{tool}_{abs(hash(flags))}.zip"
    cmd = [str(BIN / tool), "tum", str(ref), str(est), "--t_max_diff", str(MAX_DT),
           "--save_results", str(out), "--no_warnings", "--silent", *flags]
    subprocess.run(cmd, check=True, capture_output=True, timeout=60)
    with zipfile.ZipFile(out) as z:
        return json.loads(z.read("stats.json"))


def perturb(stamps, poses, rng, sigma_t=0.003, sigma_r=0.01, scale=1.0, jitter=0.004, keep=0.9):
    """A plausible estimate: noisy, rescaled, in another world frame, with jittered stamps."""
    n = len(poses)
    sel = np.sort(rng.choice(n, size=int(keep * n), replace=False))
    P = torch.from_numpy(poses[sel].copy())
    dR = so3_exp(torch.from_numpy(rng.normal(scale=sigma_r, size=(len(sel), 3))))
    P[:, :3, :3] = P[:, :3, :3] @ dR
    P[:, :3, 3] += torch.from_numpy(rng.normal(scale=sigma_t, size=(len(sel), 3)))
    world = make_pose(so3_exp(torch.tensor([[0.3, -0.2, 1.0]], dtype=torch.float64)),
                      torch.tensor([[0.5, -1.0, 2.0]], dtype=torch.float64))[0]
    P[:, :3, 3] *= scale
    P = world @ P
    t = stamps[sel] + rng.uniform(-jitter, jitter, size=len(sel))
    return t, P.numpy()


def synthetic_gt(n=300):
    t = 1000.0 + np.arange(n) / 30.0
    a = np.linspace(0, 2 * np.pi, n)
    pos = np.stack([np.cos(a), np.sin(a), 0.2 * np.sin(3 * a)], axis=1)
    rv = np.stack([0.1 * np.sin(2 * a), a, 0.05 * np.cos(a)], axis=1)
    R = so3_exp(torch.from_numpy(rv)).numpy()
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3], T[:, :3, 3] = R, pos
    return t, T


@pytest.fixture(params=["synthetic", "tum"])
def files(request, tmp_path):
    rng = np.random.default_rng(7)
    if request.param == "tum":
        root = request.getfixturevalue("tum_root")
        gt_file = root / "groundtruth.txt"
        gt_t, gt_p = read_tum_trajectory(gt_file)
    else:
        gt_t, gt_p = synthetic_gt()
        gt_file = tmp_path / "gt.txt"
        write_tum_trajectory(gt_file, gt_t, gt_p)
    est_file = tmp_path / "est.txt"
    est_t, est_p = perturb(gt_t, gt_p, rng)
    write_tum_trajectory(est_file, est_t, est_p)
    scaled_file = tmp_path / "est_scaled.txt"
    sc_t, sc_p = perturb(gt_t, gt_p, rng, scale=0.6)
    write_tum_trajectory(scaled_file, sc_t, sc_p)
    return gt_file, est_file, scaled_file


def ours(gt_file, est_file):
    gt_t, gt_p = read_tum_trajectory(gt_file)
    est_t, est_p = read_tum_trajectory(est_file)
    i, j = associate(gt_t, est_t, max_dt=MAX_DT)
    return gt_p[i], est_p[j]


def assert_close(mine: dict, evo: dict, prefix: str = ""):
    for k in KEYS:
        assert abs(mine[prefix + k] - evo[k]) < TOL, (k, mine[prefix + k], evo[k])


@pytest.mark.parametrize("align", ["se3", "sim3"])
def test_ate_matches_evo_ape(files, tmp_path, align):
    gt_file, est_file, scaled_file = files
    target = est_file if align == "se3" else scaled_file
    gt, est = ours(gt_file, target)
    evo = evo_stats(tmp_path, "evo_ape", gt_file, target, "-a" if align == "se3" else "-as")
    mine = ate(gt, est, align=align)
    assert mine["rmse"] > 1e-3  # the perturbation is real, so agreement is not trivial
    assert_close(mine, evo)
    if align == "sim3":
        assert abs(mine["scale"] - 1 / 0.6) < 0.05


@pytest.mark.parametrize("delta", [1, 30])
def test_rpe_matches_evo_rpe(files, tmp_path, delta):
    gt_file, est_file, _ = files
    gt, est = ours(gt_file, est_file)
    mine = rpe(gt, est, delta=delta)
    for relation, prefix in (("trans_part", "trans_"), ("angle_deg", "rot_")):
        evo = evo_stats(tmp_path, "evo_rpe", gt_file, est_file, "-r", relation, "-d", str(delta),
                        "-u", "f")
        assert mine[prefix + "rmse"] > 1e-4
        assert_close(mine, evo, prefix)
