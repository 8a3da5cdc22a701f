from types import SimpleNamespace

import numpy as np
import pytest
import torch
import trimesh

from neslam.geometry import Intrinsics, ray_directions
from neslam.slam.map_eval import MapEvaluator, eval_indices

CAM = Intrinsics(40.0, 40.0, 19.5, 14.5, 40, 30)


class Wall:
    """An analytic field: solid beyond z = 2, colour a ramp in world x."""

    def __init__(self):
        self.cfg = SimpleNamespace(sdf=True, beta_min=1e-3)
        self.beta = torch.tensor(1e-3)
        self.bounds = torch.tensor([[-5.0, -5.0, 0.0], [5.0, 5.0, 4.0]])

    def query(self, x, stage="fine", coarse=True):
        s = (2.0 - x[:, 2]).clamp(-0.3, 0.3)
        out = {"sdf_coarse": s, "sdf_mid": s, "sdf": s}
        if stage == "color":
            r = (0.5 + 0.2 * x[:, 0]).clamp(0, 1)
            out["color"] = torch.stack([r, torch.full_like(r, 0.3), 1 - r], -1)
        return out


def wall_frame():
    d = ray_directions(CAM).numpy()
    x = d[..., 0] * 2.0
    r = np.clip(0.5 + 0.2 * x, 0, 1)
    color = np.stack([r, np.full_like(r, 0.3), 1 - r], -1)
    return color, np.full((CAM.height, CAM.width), 2.0)


def test_eval_indices_spread_over_the_run():
    assert eval_indices(list(range(100)), 5) == [0, 25, 50, 74, 99]
    assert eval_indices([3, 4], 50) == [3, 4] and eval_indices([], 5) == []


def test_honest_metrics_of_an_exact_map():
    wall = trimesh.creation.box(extents=(20.0, 20.0, 1e-3))
    wall.apply_translation([0.0, 0.0, 2.0 + 5e-4])
    color, depth = wall_frame()
    ev = MapEvaluator(Wall(), wall, 0.1, 6.0, step=2, passes=2)
    ev.view(0, np.eye(4), CAM, color, depth)
    res = ev.summary()
    assert res["n_views"] == 1 and res["pixel_step"] == 2
    assert res["depth_l1_cm"] < 1.0 and res["psnr_db"] > 35.0
    assert res["mesh_depth_l1_cm"] < 0.1 and res["mesh_hit_pct"] == pytest.approx(100.0)


def test_the_reference_depth_never_guides_the_render():
    # the same map judged against a reference 50 cm behind it: a render that followed the
    # reference would score near 0, the field's own surface scores 50 cm
    color, depth = wall_frame()
    ev = MapEvaluator(Wall(), None, 0.1, 6.0, step=4)
    ev.view(0, np.eye(4), CAM, color, depth + 0.5)
    res = ev.summary()
    assert res["depth_l1_cm"] == pytest.approx(50.0, abs=1.5)
    assert "mesh_depth_l1_cm" not in res
    # pixels without a reference are left out of the mean
    ev2 = MapEvaluator(Wall(), None, 0.1, 6.0, step=4)
    holes = depth.copy()
    holes[:, :20] = 0.0
    ev2.view(0, np.eye(4), CAM, color, holes)
    assert ev2.sums["ref"] == (holes[2::4, 2::4] > 0).sum()


def test_without_a_field_only_the_mesh_is_scored():
    wall = trimesh.creation.box(extents=(20.0, 20.0, 1e-3))
    wall.apply_translation([0.0, 0.0, 2.0 + 5e-4])
    color, depth = wall_frame()
    ev = MapEvaluator(None, wall, 0.1, 6.0, step=2)
    assert ev.view(0, np.eye(4), CAM, color, depth + 0.1) == {}
    res = ev.summary()
    assert "depth_l1_cm" not in res and "psnr_db" not in res
    assert res["mesh_depth_l1_cm"] == pytest.approx(10.0, abs=0.1)


def test_psnr_leaves_out_pixels_without_image():
    # the frame's left third holds no image (an undistortion border): whatever the map renders
    # there must not change the PSNR, and with the mask the rest is scored exactly
    color, depth = wall_frame()
    mask = np.ones(depth.shape, bool)
    mask[:, : CAM.width // 3] = False
    spoiled = color.copy()
    spoiled[~mask] = 0.0
    full = MapEvaluator(Wall(), None, 0.1, 6.0, step=2)
    full.view(0, np.eye(4), CAM, spoiled, depth)
    masked = MapEvaluator(Wall(), None, 0.1, 6.0, step=2)
    masked.view(0, np.eye(4), CAM, spoiled, depth, image_mask=mask)
    clean = MapEvaluator(Wall(), None, 0.1, 6.0, step=2)
    clean.view(0, np.eye(4), CAM, color, depth)
    assert full.summary()["psnr_db"] < 20.0
    assert masked.summary()["psnr_db"] > 35.0
    assert masked.summary()["psnr_db"] == pytest.approx(clean.summary()["psnr_db"], abs=3.0)
