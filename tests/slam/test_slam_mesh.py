import numpy as np
import torch
import trimesh

from neslam.geometry import Intrinsics
from neslam.slam.keyframes import Keyframe
from neslam.slam.mesh import extract_mesh, small_components

CAM = Intrinsics(40.0, 40.0, 19.5, 14.5, 40, 30)


class WallAndBlob:
    """A field whose SDF has the wall the camera saw (solid beyond z = 2) and a sphere of
    radius 0.2 floating at z = 1, in space the camera saw through."""

    def __init__(self):
        self.bounds = torch.tensor([[-2.0, -2.0, 0.2], [2.0, 2.0, 2.6]])

    def sdf(self, x, chunk=65536):
        wall = 2.0 - x[:, 2]
        blob = (x - x.new_tensor([0.0, 0.0, 1.0])).norm(dim=-1) - 0.2
        return torch.minimum(wall, blob)

    def color(self, x, chunk=65536):
        return torch.full((x.shape[0], 3), 0.5)


def keyframe():
    H, W = CAM.height, CAM.width
    depth = torch.full((H, W), 2.0)
    depth[:2, :2] = 0.5  # a near reading in a corner: the extraction box reaches z = 0.5
    return Keyframe(0, 0.0, torch.zeros(H, W, 3), depth, torch.full((H, W), 0.01),
                    torch.eye(4), CAM)


def test_extract_mesh_removes_what_the_camera_saw_through():
    kfs = [keyframe()]
    raw = extract_mesh(WallAndBlob(), kfs, voxel=0.04, free_space_tol=0.0)
    stats: dict = {}
    clean = extract_mesh(WallAndBlob(), kfs, voxel=0.04, free_space_tol=0.05, stats=stats)
    z_raw, z = raw.vertices[:, 2], clean.vertices[:, 2]
    assert (z_raw < 1.5).any()  # without the test the floating sphere is there
    assert (z > 1.9).all() and len(clean.faces) > 0  # with it, only the wall is left
    assert stats["floaters"] > 0 and stats["marching_cubes"] >= len(raw.faces)
    assert len(clean.faces) == stats["marching_cubes"] - stats["unseen"] - stats["floaters"] \
        - stats["small_components"]


def test_small_components_against_a_count_of_pieces():
    big = trimesh.creation.icosphere(subdivisions=2)  # 320 faces
    small = trimesh.creation.icosphere(subdivisions=0)  # 20 faces
    small.apply_translation([5.0, 0.0, 0.0])
    mesh = trimesh.util.concatenate([big, small])
    drop = small_components(mesh.faces, 100)
    assert drop.sum() == 20 and drop[len(big.faces):].all()
    assert not small_components(mesh.faces, 0).any()
    assert small_components(mesh.faces, 10_000).all()
    assert small_components(np.zeros((0, 3), dtype=np.int64), 100).shape == (0,)


def test_keyframes_with_other_intrinsics_are_refused():
    import dataclasses

    import pytest

    from neslam.errors import ShapeError

    kf = keyframe()
    other = dataclasses.replace(kf, intrinsics=Intrinsics(41.0, 40.0, 19.5, 14.5, 40, 30))
    with pytest.raises(ShapeError, match="intrinsics"):
        extract_mesh(WallAndBlob(), [kf, other], voxel=0.04, free_space_tol=0.05)


def test_sdf_volume_in_threads_equals_one_thread():
    from neslam.field import FieldConfig, NeuralField
    from neslam.slam.mesh import grid_points, sdf_volume

    torch.manual_seed(0)
    field = NeuralField(FieldConfig(), bounds=torch.tensor([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]]))
    lo, hi = np.array([-1.0, -0.8, -0.6]), np.array([0.9, 1.0, 0.7])
    one = sdf_volume(field, lo, hi, 0.1, chunk=500)
    three = sdf_volume(field, lo, hi, 0.1, chunk=500, threads=3)
    assert one.shape == grid_points(lo, hi, 0.1)[1] and one.size > 3 * 500  # several chunks
    np.testing.assert_array_equal(one, three)


def test_grid_chunks_are_the_rows_of_the_whole_lattice():
    import numpy as np

    from neslam.slam.mesh import grid_axes, grid_points, grid_rows

    lo, hi = np.array([-0.31, 0.2, 1.0]), np.array([0.5, 0.93, 1.6])
    pts, shape = grid_points(lo, hi, 0.07)
    axes = grid_axes(lo, hi, 0.07)
    assert tuple(len(a) for a in axes) == shape
    for s, e in [(0, 1), (0, 37), (53, 301), (len(pts) - 5, len(pts))]:
        assert np.array_equal(grid_rows(axes, np.arange(s, e)), pts[s:e])


def test_decoding_only_near_what_keyframes_saw_gives_the_same_mesh():
    # the culled mesh of the whole lattice and of the lattice near the keyframes' view agree
    # face for face; the decoded share is well below the whole box
    import neslam.slam.mesh as M

    kfs = [keyframe()]
    field = WallAndBlob()
    fast = extract_mesh(field, kfs, voxel=0.04, free_space_tol=0.05)
    orig = M.seen_lattice
    try:
        M.seen_lattice = lambda *a, **k: None
        whole = extract_mesh(field, kfs, voxel=0.04, free_space_tol=0.05)
    finally:
        M.seen_lattice = orig
    assert len(fast.faces) == len(whole.faces) > 100
    np.testing.assert_allclose(fast.vertices, whole.vertices, atol=1e-6)
    lo, hi = M.observed_bounds(kfs, 0.08)
    lo, hi = np.maximum(lo, field.bounds[0].numpy()), np.minimum(hi, field.bounds[1].numpy())
    mask = M.seen_lattice(M.grid_axes(lo, hi, 0.04), 0.04, kfs, 0.1)
    assert 0.05 < mask.mean() < 0.9


def test_every_tracked_frame_decides_what_was_seen():
    # the keyframe's depth reads only the left half of the wall; a frame that was no
    # keyframe read all of it: with its view the right half stays, without it it is culled
    from neslam.slam.mesh import cull_depth, cull_views
    from neslam.slam.system import RunState

    kf = keyframe()
    kf.depth[:, CAM.width // 2:] = 0.0
    full = torch.full((CAM.height, CAM.width), 2.0)
    state = RunState(cull_depths={0: cull_depth(kf.depth), 7: cull_depth(full)},
                     position={0: 0, 7: 1}, poses=[torch.eye(4, dtype=torch.float64)] * 2)
    views = cull_views(state, CAM)
    assert len(views) == 2 and views[1].depth.shape == (8, 10)
    assert views[1].intrinsics.width == 10 and views[1].intrinsics.height == 8
    kf_only = extract_mesh(WallAndBlob(), [kf], voxel=0.04, free_space_tol=0.05)
    both = extract_mesh(WallAndBlob(), [kf], voxel=0.04, free_space_tol=0.05, views=views)
    x_kf = kf_only.vertices[kf_only.vertices[:, 2] > 1.9, 0]
    x_both = both.vertices[both.vertices[:, 2] > 1.9, 0]
    assert x_kf.max() < 0.3 and x_both.max() > 0.6  # the wall's right half: x > 0
    # the floater test reads the keyframe only: the blob in front of its left half still goes
    assert not ((np.abs(both.vertices[:, 2] - 1.0) < 0.15) & (both.vertices[:, 0] < -0.1)).any()


def test_cull_views_follow_the_poses_the_state_holds_now():
    from neslam.slam.mesh import cull_depth, cull_views
    from neslam.slam.system import RunState

    depth = torch.arange(CAM.height * CAM.width, dtype=torch.float32).reshape(CAM.height,
                                                                                CAM.width)
    d = cull_depth(depth / 1000)
    assert d.dtype == torch.float16 and d.shape == (8, 10)
    assert float(d[1, 1]) == float((depth[4, 4] / 1000).half())
    moved = torch.eye(4, dtype=torch.float64)
    moved[0, 3] = 0.25
    state = RunState(cull_depths={3: d, 9: d}, position={3: 0}, poses=[moved])
    views = cull_views(state, CAM)  # frame 9 has no pose (tracking failed): no view
    assert len(views) == 1 and views[0].pose.dtype == torch.float32
    assert float(views[0].pose[0, 3]) == 0.25
