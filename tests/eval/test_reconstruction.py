"""Mesh metrics on meshes with analytic answers, and against exact point-to-mesh distances."""

import numpy as np
import pytest
import trimesh

from neslam.errors import DataError
from neslam.eval.reconstruction import (
    load_mesh,
    mesh_metrics,
    nearest_distances,
    render_mesh_depth,
    sample_surface,
    visible_mask,
)
from neslam.geometry import Intrinsics


def square(size=1.0, z=0.0, center=(0.0, 0.0), n=8, size_x=None):
    """A flat ``size_x x size`` rectangle at height z, triangulated on an n x n grid."""
    gx = np.linspace(-1, 1, n + 1) * (size if size_x is None else size_x) / 2
    gy = np.linspace(-size / 2, size / 2, n + 1)
    x, y = np.meshgrid(gx + center[0], gy + center[1])
    v = np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=1)
    f = []
    for r in range(n):
        for c in range(n):
            a = r * (n + 1) + c
            f += [[a, a + 1, a + n + 2], [a, a + n + 2, a + n + 1]]
    return trimesh.Trimesh(v, np.array(f), process=False)


def test_nearest_distances_brute_force():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(300, 3)), rng.normal(size=(500, 3))
    ref = np.sqrt(((a[:, None] - b[None]) ** 2).sum(-1)).min(1)
    np.testing.assert_allclose(nearest_distances(a, b), ref, rtol=1e-12)


def test_plane_offset_by_1cm():
    gt, rec = square(), square(z=0.01)
    res = mesh_metrics(gt, rec, n_points=100_000)
    # Sampling adds the in-plane nearest-neighbour gap (~1.5 mm here) in quadrature to 1 cm.
    assert res["accuracy_cm"] == pytest.approx(1.0, abs=0.1)
    assert res["completion_cm"] == pytest.approx(1.0, abs=0.1)
    assert res["completion_ratio"] == pytest.approx(100.0)
    assert mesh_metrics(gt, rec, n_points=100_000, threshold=0.009)["completion_ratio"] < 1.0


def test_unit_cube_inflated_by_1cm_and_exact_distances():
    gt = trimesh.creation.box(extents=(1, 1, 1))
    rec = trimesh.creation.box(extents=(1.02, 1.02, 1.02))
    res = mesh_metrics(gt, rec, n_points=200_000)
    assert res["accuracy_cm"] == pytest.approx(1.0, abs=0.12)
    assert res["completion_cm"] == pytest.approx(1.0, abs=0.12)
    # Independent reference: exact point-to-surface distances of reconstruction samples.
    pts = sample_surface(rec, 2000, seed=1)
    _, exact, _ = trimesh.proximity.closest_point(gt, pts)
    assert exact.mean() * 100 == pytest.approx(1.0, abs=0.01)
    assert res["accuracy_cm"] >= exact.mean() * 100 - 0.01  # sampling only adds distance


def test_half_mesh_completion_ratio():
    gt = square(n=16)
    half = square(size_x=0.5, center=(-0.25, 0.0), n=16)  # the x <= 0 half
    for thr in (0.01, 0.05):
        res = mesh_metrics(gt, half, n_points=100_000, threshold=thr)
        # GT samples within thr of the half square: the half itself plus a strip thr wide.
        assert res["completion_ratio"] == pytest.approx(100 * (0.5 + thr), abs=0.7)
    assert res["accuracy_cm"] < 0.3  # every reconstructed point lies on the GT


def test_seeded_sampling_is_deterministic():
    gt, rec = square(), square(z=0.02)
    assert mesh_metrics(gt, rec, n_points=5000, seed=3) == mesh_metrics(gt, rec, n_points=5000,
                                                                        seed=3)


def occlusion_scene():
    front = square(1.0, z=2.0)
    back = square(1.0, z=3.0)  # hidden behind the front square
    side = square(1.0, z=2.0, center=(6.0, 0.0))  # outside the field of view
    return front, trimesh.util.concatenate([front, back, side])


def test_render_mesh_depth_of_a_plane():
    front, _ = occlusion_scene()
    cam = Intrinsics(100.0, 100.0, 39.5, 29.5, 80, 60)
    D = render_mesh_depth(front, np.eye(4), cam)
    hit = D > 0
    assert hit[30, 40] and not hit[0, 0]
    np.testing.assert_allclose(D[hit], 2.0, atol=1e-6)
    # the square spans +-0.25 in x/z, i.e. +-25 px about the centre at focal length 100
    assert abs(hit[30].sum() - 51) <= 1


@pytest.mark.parametrize("use_depths", [False, True])
def test_culling_keeps_only_seen_points(use_depths):
    front, gt = occlusion_scene()
    cam = Intrinsics(100.0, 100.0, 79.5, 59.5, 160, 120)
    poses = np.eye(4)[None]
    depths = render_mesh_depth(gt, poses[0], cam)[None] if use_depths else None
    pts = sample_surface(gt, 30_000, seed=0)
    seen = visible_mask(pts, poses, cam, depths=depths, mesh=gt)
    on_front = (np.abs(pts[:, 2] - 2.0) < 1e-9) & (np.abs(pts[:, 0]) < 1)
    # Interior front points are seen; back and out-of-view points are not.
    interior = on_front & (np.abs(pts[:, :2]) < 0.48).all(1)
    assert seen[interior].all()
    assert not seen[~on_front].any()
    res = mesh_metrics(gt, front, n_points=30_000, cull_poses=poses, intrinsics=cam,
                       cull_depths=depths)
    full = mesh_metrics(gt, front, n_points=30_000)
    assert res["completion_ratio"] > 99.0
    assert full["completion_ratio"] == pytest.approx(100 / 3, abs=2.0)


def test_culling_with_cameras_facing_away_is_an_error():
    front, gt = occlusion_scene()
    cam = Intrinsics(100.0, 100.0, 79.5, 59.5, 160, 120)
    away = np.diag([-1.0, 1.0, -1.0, 1.0])  # half turn about y: looks along -z
    with pytest.raises(DataError, match="visible"):
        mesh_metrics(gt, front, n_points=2000, cull_poses=away[None], intrinsics=cam)


def test_bad_meshes(tmp_path):
    with pytest.raises(DataError, match="missing.ply"):
        load_mesh(tmp_path / "missing.ply")
    empty = tmp_path / "empty.ply"
    trimesh.Trimesh(vertices=np.zeros((0, 3)), faces=np.zeros((0, 3), int)).export(empty)
    with pytest.raises(DataError, match="empty.ply"):
        load_mesh(empty)
    junk = tmp_path / "junk.ply"
    junk.write_bytes(b"ply\nformat nonsense\n\x00\x01")
    with pytest.raises(DataError, match="junk.ply"):
        load_mesh(junk)
    with pytest.raises(DataError, match="rec_mesh"):
        mesh_metrics(square(), trimesh.Trimesh())
    good = tmp_path / "good.ply"
    square().export(good)
    assert mesh_metrics(good, str(good), n_points=2000)["completion_ratio"] == 100.0
