"""Ray casting, shading and camera path of the synthetic room, against independent checks."""

import cv2
import numpy as np
import pytest
import torch
import trimesh

from neslam.data.synth import Renderer, build_room, camera_path, look_at
from neslam.data.synth.render import camera_rays
from neslam.data.synth.scene import Light, Scene, face_texcoords
from neslam.geometry import (
    depth_consistency,
    is_valid_pose,
    pixel_grid,
    pixel_rays,
    preset,
    relative_pose,
    reproject_depth,
    so3_log,
    warp_frame_depth,
)

INTR = preset("tum_fr1").without_distortion().resize(160, 120)


@pytest.fixture(scope="module")
def room():
    return build_room(seed=3, photo_dir=None)


@pytest.fixture(scope="module")
def views(room):
    poses = camera_path(40, np.random.default_rng(0), room.room_min, room.room_max)
    render = Renderer(room, INTR)
    return poses, [render(poses[i]) for i in (0, 8, 16)], render


def _plane_scene(normal, point) -> Scene:
    """One big textured plane through ``point`` with ``normal``."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    a = np.cross(n, [0.3, 0.5, 0.7])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    c = np.asarray(point, float)
    v = np.array([c + 50 * (sa * a + sb * b) for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    mesh = trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], process=False)
    axes, sign, _, _ = face_texcoords(mesh.face_normals, None)
    tex = np.random.default_rng(0).random((1, 8, 8, 3)).astype(np.float32)
    return Scene(mesh=mesh, textures=tex, face_texture=np.zeros(2, int), face_axes=axes,
                 face_sign=sign, face_origin=np.zeros((2, 2)), face_scale=np.full((2, 2), 8.0),
                 room_min=-np.ones(3), room_max=np.ones(3), obstacles=np.zeros((0, 2, 3)),
                 light=Light(direction=np.array([0.0, 0.0, 1.0])))


def test_ray_backend_is_embree(views):
    assert views[2].backend == "embree"
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    assert isinstance(views[2].intersector, RayMeshIntersector)


def test_camera_rays_match_geometry_pixel_rays():
    T = look_at(np.array([0.1, -0.2, 1.3]), np.array([2.0, 0.5, 1.0]), roll=0.1)
    o, d = camera_rays(INTR, T)
    uv = pixel_grid(INTR.height, INTR.width, dtype=torch.float64).reshape(1, -1, 2)
    o_ref, d_ref = pixel_rays(uv, INTR.matrix_tensor(dtype=torch.float64), torch.from_numpy(T))
    assert np.allclose(o, o_ref[0].numpy()) and np.allclose(d, d_ref[0].numpy(), atol=1e-12)


def test_depth_of_fronto_parallel_wall_is_its_distance():
    scene = _plane_scene([-1, 0, 0], [2.5, 0, 0])
    T = look_at(np.array([0.3, 0.0, 1.0]), np.array([5.0, 0.0, 1.0]))
    r = Renderer(scene, INTR)(T)
    assert (r["face"] >= 0).all()
    assert np.allclose(r["depth"], 2.2, atol=2e-5)


def test_depth_of_tilted_plane_matches_analytic():
    n, p0 = np.array([-0.6, 0.3, 0.2]), np.array([2.0, 0.4, 0.8])
    scene = _plane_scene(n, p0)
    T = look_at(np.array([0.0, 0.1, 1.0]), np.array([2.0, 0.6, 0.7]), roll=0.2)
    r = Renderer(scene, INTR)(T)
    o, d = camera_rays(INTR, T)
    t = ((p0 - o) @ n) / (d @ n)  # ray parameter = camera depth as d has camera z = 1
    assert (r["face"] >= 0).all()
    assert np.allclose(r["depth"].ravel(), t, rtol=2e-5)


def test_room_depth_equals_reference_intersector(room, views):
    """Embree depth vs trimesh's pure-Python intersector on a subset of pixels."""
    poses, frames, _ = views
    o, d = camera_rays(INTR, poses[8])
    idx = np.random.default_rng(0).choice(len(o), 300, replace=False)
    ref = trimesh.ray.ray_triangle.RayMeshIntersector(room.mesh)
    tri, ray, loc = ref.intersects_id(o[idx], d[idx], multiple_hits=False, return_locations=True)
    z_ref = (loc - o[idx][ray]) @ poses[8][:3, 2]
    z = frames[1]["depth"].ravel()[idx][ray]
    assert len(ray) == len(idx)
    assert np.median(np.abs(z - z_ref)) < 1e-5 and np.mean(np.abs(z - z_ref) < 1e-4) > 0.97


def test_reprojection_reproduces_other_views_depth(views):
    """Back-project view a with its GT pose, project into b: b's depth must agree."""
    poses, frames, _ = views
    K = INTR.matrix_tensor(dtype=torch.float64)
    for a, b in ((0, 1), (1, 2)):
        da = torch.from_numpy(frames[a]["depth"]).double()[None, None]
        db = torch.from_numpy(frames[b]["depth"]).double()[None, None]
        T_b_a = relative_pose(torch.from_numpy(poses[8 * b]), torch.from_numpy(poses[8 * a]))
        _, z_in_b = reproject_depth(da, T_b_a[None], K)
        db_at, inside = warp_frame_depth(db, da, T_b_a[None], K)  # b's depth, sampled bilinearly
        inside = inside[0, 0] > 0
        assert inside.sum() > 0.5 * inside.numel()
        err = (db_at[0, 0] - z_in_b[0])[inside].abs()
        # Only occlusion boundaries (and bilinear mixing across them) may disagree.
        assert err.median() < 1e-3
        assert (err < 0.005 + 0.002 * z_in_b[0][inside]).double().mean() > 0.9
        ok = depth_consistency(da, db, T_b_a[None], K, abs_thresh=0.02, rel_thresh=0.02)
        assert ok.sum() / inside.sum() > 0.9


def test_lambertian_colour_is_view_consistent(views):
    poses, frames, _ = views
    K = INTR.matrix_tensor(dtype=torch.float64)
    ca = torch.from_numpy(frames[0]["color"]).double().permute(2, 0, 1)[None]
    db = torch.from_numpy(frames[1]["depth"]).double()[None, None]
    T_a_b = relative_pose(torch.from_numpy(poses[0]), torch.from_numpy(poses[8]))
    warped, mask = warp_frame_depth(ca, db, T_a_b[None], K)
    cb = torch.from_numpy(frames[1]["color"]).double().permute(2, 0, 1)[None]
    err = (warped - cb).abs().mean(1, keepdim=True)[mask > 0]
    assert mask.sum() > 0.5 * mask.numel()
    assert err.median() < 0.03


def test_shading_varies_with_surface_orientation(room, views):
    _, frames, _ = views
    face = frames[0]["face"]
    normals = room.mesh.face_normals[face[face >= 0]]
    assert len(np.unique(np.abs(normals).argmax(1))) >= 2
    lum = frames[0]["color"].mean(-1)
    assert lum.std() > 0.05 and 0.15 < lum.mean() < 0.9


def test_frames_have_trackable_texture(room):
    intr = preset("tum_fr1").without_distortion().resize(320, 240)
    render = Renderer(room, intr)
    poses = camera_path(200, np.random.default_rng(1), room.room_min, room.room_max)
    orb = cv2.ORB_create(1000)
    for T in poses[::50]:
        gray = cv2.cvtColor((render(T)["color"] * 255).astype(np.uint8), cv2.COLOR_RGB2GRAY)
        corners = cv2.goodFeaturesToTrack(gray, 1000, 0.01, 5)
        assert corners is not None and len(corners) > 200
        assert len(orb.detect(gray, None)) > 200
        assert np.abs(cv2.Sobel(gray, cv2.CV_32F, 1, 0)).mean() > 5.0


def test_camera_path_is_valid_and_smooth(room):
    for n in (30, 300, 900):
        P = camera_path(n, np.random.default_rng(n), room.room_min, room.room_max)
        T = torch.from_numpy(P)
        assert P.shape == (n, 4, 4) and bool(is_valid_pose(T).all())
        rel = relative_pose(T[:-1], T[1:])
        step_cm = rel[:, :3, 3].norm(dim=1) * 100
        rot_deg = so3_log(rel[:, :3, :3]).norm(dim=1).rad2deg()
        assert 0.4 < step_cm.mean() < 1.5 and step_cm.max() < 1.5
        assert 0.3 < rot_deg.mean() < 1.0 and rot_deg.max() < 1.2
        accel_cm = np.linalg.norm(np.diff(P[:, :3, 3], 2, axis=0), axis=1) * 100
        assert accel_cm.max() < 0.05  # hand-held smooth, no jumps


def test_camera_stays_clear_of_walls_and_furniture(room):
    P = camera_path(1200, np.random.default_rng(7), room.room_min, room.room_max)
    pos = P[:, :3, 3]
    assert (pos > room.room_min + 1.0).all() and (pos < room.room_max - 1.0).all()
    for lo, hi in room.obstacles:
        gap = np.maximum(np.maximum(lo - pos, pos - hi), 0)
        assert np.linalg.norm(gap, axis=1).min() > 0.3
    # A full loop sees every wall: the viewing direction covers all headings.
    heading = np.degrees(np.arctan2(P[:, 1, 2], P[:, 0, 2]))
    assert np.histogram(heading, bins=8, range=(-180, 180))[0].min() > 0


def test_scene_is_closed_and_seeded():
    a, b, c = build_room(0, None), build_room(0, None), build_room(1, None)
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert np.array_equal(a.textures, b.textures)
    assert a.mesh.vertices.shape != c.mesh.vertices.shape or not np.allclose(
        a.mesh.vertices, c.mesh.vertices)
    size = a.room_max - a.room_min
    assert (3.5 < size[:2]).all() and (size[:2] < 4.5).all() and 2.4 < size[2] < 2.8
    assert len(a.obstacles) >= 3
    assert np.allclose(a.mesh.bounds, np.stack([a.room_min, a.room_max]), atol=1e-9)


def test_look_at_is_opencv_camera():
    """z towards the target, x right, y down: a point above the target images above centre."""
    from neslam.geometry import world_to_pixels

    T = look_at(np.array([0.0, 0.0, 1.0]), np.array([3.0, 0.0, 1.0]))
    pts = torch.tensor([[[3.0, 0.0, 1.0], [3.0, 0.0, 1.5], [3.0, -0.5, 1.0]]], dtype=torch.float64)
    uv, z = world_to_pixels(pts, INTR.matrix_tensor(dtype=torch.float64), torch.from_numpy(T))
    assert torch.allclose(uv[0, 0], torch.tensor([INTR.cx, INTR.cy], dtype=torch.float64))
    assert uv[0, 1, 1] < INTR.cy  # up in the world is up in the image
    assert uv[0, 2, 0] > INTR.cx  # -y is to the right when looking along +x with z up
    assert torch.allclose(z, torch.full((1, 3), 3.0, dtype=torch.float64))
