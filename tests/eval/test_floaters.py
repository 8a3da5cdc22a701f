import numpy as np
import pytest
import torch
import trimesh

from neslam.eval.floaters import floater_share
from neslam.geometry import Intrinsics

CAM = Intrinsics(40.0, 40.0, 19.5, 14.5, 40, 30)


def square(size, z, centre=(0.0, 0.0)):
    m = trimesh.creation.box(extents=(size, size, 1e-4))
    m.apply_translation([centre[0], centre[1], z])
    return m


def test_floater_share_is_the_area_in_front_of_the_observed_wall():
    # the camera saw a wall at 2 m; the mesh holds that wall (1 m^2, in view) and a square
    # 1 m in front of it of a quarter of its area: 20 % of all area floats
    wall, floater = square(1.0, 2.0), square(0.5, 1.0)
    mesh = trimesh.util.concatenate([wall, floater])
    depth = torch.full((1, 30, 40), 2.0)
    share = floater_share(mesh, torch.eye(4)[None], depth, CAM, tol=0.05, n_points=40_000)
    assert share == pytest.approx(20.0, abs=1.0)
    # the wall alone has none, and a view without depth readings sees no floater
    assert floater_share(wall, torch.eye(4)[None], depth, CAM) == 0.0
    assert floater_share(mesh, torch.eye(4)[None], torch.zeros(1, 30, 40), CAM) == 0.0
    assert np.isnan(floater_share(trimesh.Trimesh(), torch.eye(4)[None], depth, CAM))
