import numpy as np
import torch
import trimesh

from neslam.geometry import Intrinsics, is_valid_pose, look_at, make_intersector, render_mesh_depth


def test_look_at_points_the_optical_axis_at_the_target():
    eye, target = np.array([0.5, -1.0, 1.2]), np.array([3.0, 2.0, 0.8])
    T = look_at(eye, target, roll=0.3)
    assert is_valid_pose(torch.from_numpy(T)[None]).all()
    z = (target - eye) / np.linalg.norm(target - eye)
    assert np.allclose(T[:3, 2], z) and np.allclose(T[:3, 3], eye)
    # without roll, image "down" (+y) points to world -z (up is +z)
    T0 = look_at(eye, target)
    assert T0[2, 1] < 0


def test_render_mesh_depth_of_a_wall_is_its_distance():
    wall = trimesh.creation.box(extents=(10.0, 10.0, 0.01))
    wall.apply_translation([0.0, 0.0, 2.5])  # faces at z = 2.495 and 2.505
    cam = Intrinsics(50.0, 50.0, 19.5, 14.5, 40, 30)
    inter, backend = make_intersector(wall)
    d = render_mesh_depth(wall, np.eye(4), cam, intersector=inter)
    assert backend == "embree"
    assert np.allclose(d, 2.495, atol=1e-4)
    # looking away: nothing is hit
    back = look_at(np.zeros(3), np.array([0.0, 0.0, -1.0]), up=(0.0, 1.0, 0.0))
    assert (render_mesh_depth(wall, back, cam) == 0).all()


def test_cast_mesh_hits_the_faces_the_rays_point_at():
    from neslam.geometry import cast_mesh

    wall = trimesh.creation.box(extents=(10.0, 10.0, 0.01))
    wall.apply_translation([0.0, 0.0, 2.5])
    cam = Intrinsics(50.0, 50.0, 19.5, 14.5, 40, 30)
    hits = cast_mesh(wall, np.eye(4), cam)
    assert (hits["face"] >= 0).all() and np.allclose(hits["depth"], 2.495, atol=1e-4)
    # every hit point lies on the ray of its pixel, at its depth
    np.testing.assert_allclose(hits["points"], hits["dirs"] * hits["depth"][..., None],
                               atol=1e-6)
    # the hit triangle holds the hit point: its face normal faces the camera (-z)
    assert np.allclose(wall.face_normals[hits["face"].reshape(-1)], [0, 0, -1])
    empty = cast_mesh(trimesh.Trimesh(), np.eye(4), cam)
    assert (empty["face"] == -1).all() and (empty["depth"] == 0).all()
