import numpy as np
import pytest
import torch

from neslam.errors import ShapeError
from neslam.geometry import Intrinsics, pixel_grid, preset, ray_directions, undistort_maps


def test_resize_matches_cv2_pixel_centres():
    intr = Intrinsics(500.0, 490.0, 319.5, 239.5, 640, 480)
    half = intr.resize(320, 240)
    # cv2.resize maps pixel centres u -> (u + 0.5) * s - 0.5: a centred principal point stays
    assert half.cx == pytest.approx(159.5)
    assert half.cy == pytest.approx(119.5)
    assert half.fx == pytest.approx(250.0)
    # the ray through a scaled pixel equals the ray through the original pixel
    u, v = 100.0, 50.0
    u2, v2 = (u + 0.5) * 0.5 - 0.5, (v + 0.5) * 0.5 - 0.5
    assert (u - intr.cx) / intr.fx == pytest.approx((u2 - half.cx) / half.fx)
    assert (v - intr.cy) / intr.fy == pytest.approx((v2 - half.cy) / half.fy)


def test_resize_round_trip_and_crop():
    intr = preset("tum_fr1")
    back = intr.resize(320, 240).resize(640, 480)
    assert np.allclose(back.matrix(), intr.matrix())
    c = intr.crop(10, 20, 600, 400)
    assert (c.width, c.height) == (600, 400)
    assert c.cx == pytest.approx(intr.cx - 10) and c.cy == pytest.approx(intr.cy - 20)
    with pytest.raises(ShapeError):
        intr.crop(100, 0, 600, 480)


def test_bad_intrinsics_rejected():
    with pytest.raises(ShapeError, match="focal"):
        Intrinsics(0.0, 1.0, 0, 0, 10, 10)
    with pytest.raises(ShapeError, match="finite"):
        Intrinsics(float("nan"), 1.0, 0, 0, 10, 10)
    with pytest.raises(ShapeError, match="size"):
        Intrinsics(1.0, 1.0, 0, 0, 0, 10)
    with pytest.raises(KeyError, match="known"):
        preset("nope")


def test_ray_directions_hit_their_pixels():
    intr = Intrinsics(200.0, 210.0, 40.2, 29.7, 80, 60)
    d = ray_directions(intr, dtype=torch.float64)
    assert d.shape == (60, 80, 3)
    K = torch.tensor(intr.matrix())
    uvw = d.reshape(-1, 3) @ K.T
    uv = uvw[:, :2] / uvw[:, 2:]
    assert torch.allclose(uv, pixel_grid(60, 80, dtype=torch.float64).reshape(-1, 2), atol=1e-9)


def test_from_matrix_round_trip():
    intr = preset("scannet")
    assert Intrinsics.from_matrix(torch.tensor(intr.matrix()), 640, 480) == intr
    with pytest.raises(ShapeError):
        Intrinsics.from_matrix(np.eye(4), 10, 10)


def test_undistort_maps_agree_with_undistort_points():
    import cv2

    intr = preset("tum_fr1")
    mx, my = undistort_maps(intr)
    # the map at an undistorted pixel gives the distorted source pixel; undistortPoints inverts it
    u, v = 50, 400
    src = np.array([[[mx[v, u], my[v, u]]]], dtype=np.float64)
    und = cv2.undistortPoints(src, intr.matrix(), np.array(intr.dist), P=intr.matrix())
    assert np.allclose(und.ravel(), [u, v], atol=0.05)


@pytest.mark.parametrize("step", [1, 2, 3, 8])
def test_subsample_keeps_the_rays_of_the_pixels_it_keeps(step):
    cam = Intrinsics(517.3, 516.5, 318.6 / 2, 255.3 / 2, 320, 240)
    sub = cam.subsample(step)
    o = step // 2
    full = ray_directions(cam)[o::step, o::step]
    assert (sub.height, sub.width) == tuple(full.shape[:2])
    torch.testing.assert_close(ray_directions(sub), full)
    with pytest.raises(ShapeError):
        cam.subsample(0)
    with pytest.raises(ShapeError):
        Intrinsics(10.0, 10.0, 1.0, 1.0, 3, 3).subsample(8)
