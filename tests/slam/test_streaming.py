"""neslam.SLAM: frames fed one at a time run the same step as `neslam run`."""

import numpy as np
import pytest

from neslam.data import open_dataset
from neslam.data.trajectory import read_tum_trajectory
from neslam.errors import ConfigError, DataError, ShapeError
from neslam.slam import SLAM, NeSLAM


@pytest.mark.parametrize("mode", ["sequential", "parallel"])
def test_stream_gives_the_folder_runs_trajectory_bit_for_bit(tiny_room, fast_cfg, tmp_path,
                                                             mode):
    cfg = fast_cfg(f"mode={mode}", "dataset=synthetic", "output.mesh=false",
                   "output.n_renders=0", "output.eval_views=0")
    ds = open_dataset(tiny_room)
    NeSLAM(cfg).run(ds, tmp_path / "run")
    _, want = read_tum_trajectory(tmp_path / "run" / "trajectory.txt")
    with SLAM(cfg, ds.intrinsics) as slam:
        stamps = ds.timestamps()
        for i in range(len(ds)):
            f = ds[i]
            slam.track(f.color, f.depth, stamps[i], pose=f.pose if i == 0 else None)
    got = slam.poses
    # the file holds 9 decimals of the poses: the same text is the same trajectory
    from neslam.data.trajectory import tum_lines

    assert tum_lines(stamps, got) == tum_lines(stamps, want)


def test_stream_mesh_render_save_and_bad_frames(tiny_room, fast_cfg, tmp_path):
    import cv2

    from neslam.cli import main

    cfg = fast_cfg("mode=parallel", "dataset=synthetic")
    ds = open_dataset(tiny_room)
    slam = SLAM(cfg, ds.intrinsics)
    with pytest.raises(DataError, match="nothing is mapped"):
        slam.mesh()
    H, W = ds.intrinsics.height, ds.intrinsics.width
    for i in range(5):
        f = ds[i]
        rgb8 = (f.color * 255 + 0.5).astype(np.uint8)  # uint8 colour, uint16 depth units
        pose = slam.track(rgb8, (f.depth * 5000).astype(np.uint16), 0.1 * i)
        assert pose.shape == (4, 4) and np.isfinite(pose).all()
    with pytest.raises(ShapeError, match="color must be"):
        slam.track(np.zeros((H, W + 1, 3), np.uint8), f.depth, 1.0)
    with pytest.raises(ShapeError, match="depth must be"):
        slam.track(f.color, np.zeros((H, W), bool), 1.0)
    with pytest.raises(DataError, match="not after the last one"):
        slam.track(f.color, f.depth, 0.1)
    view = slam.render(slam.poses[-1], step=2)
    assert view["color"].shape == (H // 2, W // 2, 3) and np.isfinite(view["depth"]).all()
    mesh = slam.mesh(voxel=0.1)
    assert len(mesh.faces) > 50
    slam.close()
    with pytest.raises(ConfigError, match="iters"):
        slam.refine_map(-1)
    poses, color = slam.poses.copy(), slam.engine.field.grids["color"].feat.detach().clone()
    slam.refine_map(3)  # the final pass: the map moves, the trajectory stays
    np.testing.assert_array_equal(slam.poses, poses)
    assert not np.array_equal(slam.engine.field.grids["color"].feat.detach().numpy(),
                              color.numpy())
    root = slam.save(tmp_path / "live")
    assert {"config.yaml", "trajectory.txt", "mesh.ply", "checkpoint.pt"} <= \
        {p.name for p in root.iterdir()}
    assert main(["render", str(root), "--frames", "4", "--step", "2",
                 "--out", str(tmp_path / "r")]) == 0
    assert cv2.imread(str(tmp_path / "r" / "frame_00004_color.png")) is not None


def test_stream_needs_a_preset_or_a_dataset_kind(tiny_room, fast_cfg):
    ds = open_dataset(tiny_room)
    with pytest.raises(ConfigError, match="no dataset to detect"):
        SLAM(fast_cfg(), ds.intrinsics)  # dataset: auto
    with pytest.raises(ShapeError, match="intrinsics"):
        SLAM("synthetic", np.eye(3))
    s = SLAM("tum", ds.intrinsics)  # the shipped preset by name
    assert s.cfg.dataset == "tum"
    s.close()
