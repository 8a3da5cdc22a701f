"""TSDF fusion (analytic plane, synthetic room vs its GT mesh) and COLMAP (runs or fails
into a result, never raises)."""

import os

import numpy as np
import pytest

from neslam.baselines.colmap import ColmapConfig, run_colmap
from neslam.baselines.tsdf import TSDFConfig, TSDFVolume, fuse_dataset, write_mesh_ply
from neslam.errors import DataError, ShapeError
from neslam.geometry import Intrinsics

from .conftest import FrameList, blank_frame


def test_tsdf_plane_is_where_the_depth_says():
    """A wall 1.5 m in front of the camera: the mesh lies on z = 1.5 within a voxel/4."""
    intr = Intrinsics(100.0, 100.0, 39.5, 29.5, 80, 60)
    depth = np.full((60, 80), 1.5, np.float32)
    vol = TSDFVolume(np.array([[-0.5, -0.4, 1.0], [0.5, 0.4, 2.0]]), TSDFConfig(voxel_size=0.02))
    T = np.eye(4)
    for dx in (-0.02, 0.0, 0.02):
        T[0, 3] = dx
        vol.integrate(depth, intr, T)
    v, f, _ = vol.mesh()
    assert len(f) > 100
    np.testing.assert_allclose(v[:, 2], 1.5, atol=0.005)


def test_tsdf_bad_input():
    intr = Intrinsics(100.0, 100.0, 39.5, 29.5, 80, 60)
    vol = TSDFVolume(np.array([[-0.5, -0.4, 1.0], [0.5, 0.4, 2.0]]))
    with pytest.raises(DataError, match="no surface"):
        vol.mesh()  # nothing fused yet
    with pytest.raises(ShapeError):
        vol.integrate(np.zeros((10, 10), np.float32), intr, np.eye(4))
    with pytest.raises(ShapeError, match="not finite"):
        vol.integrate(np.ones((60, 80), np.float32), intr, np.full((4, 4), np.nan))
    with pytest.raises(ShapeError, match="bounds"):
        TSDFVolume(np.array([[0, 0, 0], [-1, 1, 1]]))


def test_tsdf_gt_poses_against_gt_mesh(small_dataset, synth_small, tmp_path):
    """Fusing the noisy depth at GT poses gives the GT room within a few cm."""
    import trimesh

    from neslam.eval.reconstruction import mesh_metrics

    vol = fuse_dataset(small_dataset, small_dataset.gt_poses(), TSDFConfig(voxel_size=0.03),
                       progress=False)
    v, f, c = vol.mesh()
    write_mesh_ply(tmp_path / "mesh.ply", v, f, c)
    rec = trimesh.load(tmp_path / "mesh.ply", process=False)
    assert len(rec.faces) == len(f)
    gt = small_dataset.gt_poses()
    m = mesh_metrics(synth_small / "mesh.ply", rec, n_points=20_000, cull_poses=gt[::5],
                     intrinsics=small_dataset.intrinsics)
    # measured 3.6 / 2.1 cm / 95.6 % (3 cm voxels, Kinect-like noise at 2-3.5 m)
    assert m["accuracy_cm"] < 5.0
    assert m["completion_cm"] < 3.0
    assert m["completion_ratio"] > 90.0


@pytest.mark.skipif(not os.environ.get("NESLAM_SLOW_TESTS"),
                    reason="COLMAP needs ~50 frames of parallax (~1 min); set NESLAM_SLOW_TESTS=1."
                           " The benchmark (benchmarks/run_bench.py) runs it on 100 frames.")
def test_colmap_registers_most_frames(tmp_path):
    from neslam.data import open_dataset
    from neslam.data.synth import generate
    from neslam.eval.trajectory import evaluate_trajectory

    ds = open_dataset(generate(tmp_path / "room", n_frames=48, width=320, height=240, seed=0,
                               progress=False))
    res = run_colmap(ds, ColmapConfig(subsample=4, matching="exhaustive", max_runtime=120))
    assert res.extra["failed"] is None, res.extra["failed"]
    assert res.extra["submitted"] == 12
    assert res.extra["registration_rate"] >= 0.75
    ev = evaluate_trajectory(ds.timestamps(), ds.gt_poses(), res.timestamps, res.poses,
                             align="sim3")
    # monocular, so Sim(3); measured 8.4 cm on this clip (12 views, ~35 cm of travel)
    assert ev["ate"]["rmse"] < 0.12
    assert not ev["nothing_tracked"]


def test_colmap_runs_on_a_short_clip(small_dataset):
    """The whole pycolmap pipeline runs in a few seconds and reports its registrations,
    registered or not (20 frames are too few degrees of parallax to count on it)."""
    res = run_colmap(small_dataset, ColmapConfig(subsample=4, matching="exhaustive",
                                                 max_runtime=30, init_min_tri_angle=2.0))
    assert res.extra["submitted"] == 5
    assert 0.0 <= res.extra["registration_rate"] <= 1.0
    if res.extra["failed"] is None:
        assert len(res.poses) == res.extra["registered"] >= 3
        assert np.isfinite(res.poses).all()
        assert set(res.indices) <= set(range(0, 20, 4))


def test_colmap_failure_is_a_result(small_dataset):
    blank = FrameList([blank_frame(small_dataset[i]) for i in range(6)], small_dataset.root)
    res = run_colmap(blank, ColmapConfig(subsample=1, matching="exhaustive"))
    assert res.extra["failed"]
    assert res.extra["registration_rate"] == 0.0
    assert len(res.poses) == 0
