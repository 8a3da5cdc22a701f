"""Mapping rays from pixels without depth: the nearest fill and the rays drawn from it."""

import numpy as np
import torch

from neslam.geometry import Intrinsics, pose_inverse
from neslam.slam.keyframes import Keyframe, hole_fill
from neslam.slam.mapper import Mapper, sample_window_holes

CAM = Intrinsics(20.0, 20.0, 9.5, 7.5, 20, 16)


def brute_nearest(depth, hole):
    have = np.argwhere(depth > 0)
    out = []
    for y, x in np.argwhere(hole):
        d2 = ((have - [y, x]) ** 2).sum(1)
        best = have[d2 == d2.min()]
        out.append(sorted(depth[b[0], b[1]] for b in best))
    return out


def test_hole_fill_is_the_nearest_measured_depth():
    rng = np.random.default_rng(0)
    depth = rng.uniform(1.0, 3.0, (16, 20)).astype(np.float32)
    depth[rng.random((16, 20)) < 0.4] = 0.0
    color = rng.uniform(0.1, 1.0, (16, 20, 3)).astype(np.float32)
    color[:, :2] = 0.0  # an undistortion border: no image there
    idx, fill = hole_fill(torch.from_numpy(depth), torch.from_numpy(color))
    hole = (depth == 0) & (color.max(-1) > 0)
    assert sorted(idx.tolist()) == np.flatnonzero(hole).tolist()
    # ties between equally near pixels may pick any of them
    for f, options in zip(fill.tolist(), brute_nearest(depth, hole)):
        assert any(abs(f - o) < 1e-6 for o in options)
    # an explicit image mask wins over the black test
    mask = np.ones((16, 20), bool)
    mask[:, -3:] = False
    idx2, _ = hole_fill(torch.from_numpy(depth), torch.from_numpy(color), torch.from_numpy(mask))
    assert sorted(idx2.tolist()) == np.flatnonzero((depth == 0) & mask).tolist()
    # no depth at all, or no hole: nothing to fill
    assert hole_fill(torch.zeros(16, 20), torch.from_numpy(color))[0].numel() == 0
    assert hole_fill(torch.ones(16, 20), torch.from_numpy(color))[0].numel() == 0


def keyframe(depth, pose):
    color = torch.rand(16, 20, 3, generator=torch.Generator().manual_seed(1)) * 0.9 + 0.05
    std = torch.where(depth > 0, torch.full_like(depth, 0.01), torch.zeros_like(depth))
    return Keyframe(0, 0.0, color, depth, std, pose, CAM)


def test_hole_rays_start_at_hole_pixels_and_carry_the_fill():
    depth = torch.full((16, 20), 2.0)
    depth[4:10, 5:12] = 0.0
    pose = torch.eye(4)
    pose[:3, 3] = torch.tensor([0.3, -0.2, 0.5])
    kf = keyframe(depth, pose)
    rays = sample_window_holes([kf], 64, 0.2, torch.Generator().manual_seed(0))
    assert len(rays) == 64
    torch.testing.assert_close(rays.depth, torch.full((64,), 2.0))
    assert (rays.std == 0.2).all()
    # each ray's point at its fill depth projects back into the hole, at that depth
    pts = rays.origins + rays.depth[:, None] * rays.dirs
    cam = (pose_inverse(pose) @ torch.cat([pts, torch.ones(64, 1)], 1).T).T[:, :3]
    torch.testing.assert_close(cam[:, 2], rays.depth, atol=1e-4, rtol=1e-4)
    u = (CAM.fx * cam[:, 0] / cam[:, 2] + CAM.cx).round().long()
    v = (CAM.fy * cam[:, 1] / cam[:, 2] + CAM.cy).round().long()
    assert ((u >= 5) & (u < 12) & (v >= 4) & (v < 10)).all()
    torch.testing.assert_close(rays.color, kf.color[v, u])
    assert sample_window_holes([keyframe(torch.full((16, 20), 2.0), pose)], 8, 0.2) is None


def test_hole_rays_enter_the_colour_stage_only(tiny_room, fast_cfg):
    from neslam.data import open_dataset
    from neslam.slam import NeSLAM
    from neslam.slam.keyframes import frame_points

    torch.set_num_threads(1)
    cfg = fast_cfg("mapping.hole_rays=32")
    ds = open_dataset(tiny_room)
    slam = NeSLAM(cfg)
    slam.out = None
    frame = ds[0]
    kf = slam._prepare(frame, torch.from_numpy(frame.pose))
    kf.depth[:10] = 0.0  # a band without depth
    kf.valid_idx = torch.nonzero(kf.depth.reshape(-1) > 0)[:, 0]
    field = slam._make_field(frame_points(kf, 1024, torch.Generator().manual_seed(0)), kf.pose)
    parts = Mapper.from_config(field, cfg, 0).optimize([kf], 5)
    assert "hole_color" in parts and np.isfinite(parts["hole_color"])
    parts = Mapper.from_config(field, fast_cfg(), 0).optimize([kf], 5)
    assert "hole_color" not in parts
