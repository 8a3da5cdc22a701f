"""Pseudo-GT depth from TSDF fusion at known poses (neslam.nets.pseudo_depth)."""

import numpy as np
import pytest
import torch

from neslam.errors import ConfigError, DataError, ShapeError
from neslam.nets.pseudo_depth import (
    PseudoDepthConfig,
    near_depth_edge,
    pseudo_gt_depth,
    trusted_mask,
    weight_at,
)


def test_near_depth_edge_marks_both_sides_of_a_step_within_the_radius():
    d = np.ones((5, 12), np.float32)
    d[:, 6:] = 2.0  # a 1 m step between columns 5 and 6
    d[0, 0] = 0.0  # a hole: its neighbours are near an edge, the hole itself is not
    got = near_depth_edge(d, radius=1, jump=0.1)
    want = np.zeros_like(got)
    want[:, 4:8] = True
    want[:2, :3] = want[2, :2] = True  # 1 px around the hole's two neighbours
    want[0, 0] = False
    np.testing.assert_array_equal(got, want)
    ramp = np.tile(np.linspace(1.0, 2.0, 12, dtype=np.float32), (5, 1))  # 9 cm steps
    assert not near_depth_edge(ramp, 3, 0.1).any() and near_depth_edge(ramp, 0, 0.05).all()


def test_trusted_mask_keeps_observed_agreeing_hits_only():
    cfg = PseudoDepthConfig(min_weight=3, max_disagreement=0.03, rel_disagreement=0.0,
                            edge_radius=0, edge_jump=100.0)
    pgt = np.array([[1.0, 1.0, 1.0, 0.0, 1.0, 9.0]])
    w = np.array([[5, 5, 2, 5, 5, 5]], np.float32)
    raw = np.array([[1.02, 0.0, 1.0, 1.0, 1.05, 9.0]])
    # agrees / hole (filled) / seen twice / no hit / disagrees by 5 cm / beyond max_depth
    assert trusted_mask(pgt, w, raw, cfg).tolist() == [[True, True, False, False, False, False]]
    with pytest.raises(ShapeError):
        trusted_mask(pgt, w[:, :3], raw, cfg)


def test_weight_at_reads_the_nearest_voxel_and_zero_outside():
    from neslam.baselines.tsdf import TSDFConfig, TSDFVolume

    vol = TSDFVolume(np.array([[0.0, 0, 0], [1, 1, 1]]), TSDFConfig(voxel_size=0.25,
                                                                      truncation=0.5),
                     color=False)
    vol.weight[:] = torch.arange(len(vol.weight), dtype=torch.float32)
    pts = np.array([[0.26, 0.0, 0.0], [0.0, 0.0, 0.49], [5.0, 0, 0], [-0.2, 0, 0]])
    # index (1, 0, 0) -> 1 * 5 * 5; (0, 0, 2) -> 2
    assert weight_at(vol, pts).tolist() == [25.0, 2.0, 0.0, 0.0]


def test_config_is_checked():
    with pytest.raises(ConfigError, match="min_weight"):
        PseudoDepthConfig(min_weight=0).validate()
    with pytest.raises(ConfigError, match="edge_radius"):
        PseudoDepthConfig(edge_jump=0).validate()
    with pytest.raises(ConfigError, match="voxel_size"):
        PseudoDepthConfig(voxel_size=0).validate()


def test_pseudo_gt_is_closer_to_clean_depth_than_the_sensor_and_fills_holes(small_dataset):
    frames = small_dataset.frames[:12]
    rng = np.random.default_rng(0)
    holed = []
    for f in frames:  # a 40x40 hole per frame that the other views saw
        d = f.depth.copy()
        y, x = rng.integers(40, 160), rng.integers(40, 240)
        d[y:y + 40, x:x + 40] = 0
        holed.append(type(f)(**{**f.__dict__, "depth": d}))
    from tests.baselines.conftest import FrameList

    ds = FrameList(holed, None, frames[0].intrinsics, small_dataset.gt_poses()[:12])
    out = pseudo_gt_depth(ds, cfg=PseudoDepthConfig(min_weight=3), progress=False)
    clean = np.stack([f.depth_clean for f in frames])
    raw, pgt, valid = out["raw"], out["depth"], out["valid"]
    assert out["color"].shape == (12, 240, 320, 3) and valid.mean() > 0.6
    m = valid & (raw > 0) & (clean > 0)
    e_pgt, e_raw = np.abs(pgt - clean)[m].mean(), np.abs(raw - clean)[m].mean()
    assert e_pgt < 0.8 * e_raw, (e_pgt, e_raw)
    h = valid & (raw == 0) & (clean > 0)
    assert h.sum() > 5000 and np.abs(pgt - clean)[h].mean() < 0.02


def test_no_pose_is_a_data_error(small_dataset):
    from tests.baselines.conftest import FrameList

    frames = small_dataset.frames[:2]
    ds = FrameList(frames, None, frames[0].intrinsics, np.full((2, 4, 4), np.nan))
    with pytest.raises(DataError, match="no ground-truth pose"):
        pseudo_gt_depth(ds, progress=False)
    with pytest.raises(ShapeError):
        pseudo_gt_depth(ds, poses=np.eye(4)[None], progress=False)
