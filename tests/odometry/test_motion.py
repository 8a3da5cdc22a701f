"""neslam.odometry.motion: pose repair and the constant-velocity model."""

import numpy as np
import torch

from neslam.geometry import se3_exp
from neslam.odometry import MotionModel


def test_orthonormalize_repairs_drifted_rotation():
    from neslam.geometry import is_valid_pose
    from neslam.odometry.motion import orthonormalize

    T = se3_exp(torch.tensor([[0.1, 0.2, 0.3, 0.3, -0.2, 0.1]], dtype=torch.float64))[0].numpy()
    bad = T.copy()
    bad[:3, :3] *= 1.01  # a float32 chain's worth of scale drift, and more
    assert not bool(is_valid_pose(torch.from_numpy(bad)))
    fixed = orthonormalize(bad)
    assert bool(is_valid_pose(torch.from_numpy(fixed), atol=1e-9))
    np.testing.assert_allclose(fixed, T, atol=1e-9)


def test_motion_model_constant_velocity():
    step = se3_exp(torch.tensor([[0.01, 0.0, 0.02, 0.0, 0.03, 0.0]], dtype=torch.float64))[0]
    step = step.numpy()
    mm = MotionModel(damping=0.5)
    mm.update(np.eye(4))
    mm.update(step)
    np.testing.assert_allclose(mm.predict(), step @ step, atol=1e-12)
    coasted = mm.coast()
    np.testing.assert_allclose(coasted, step @ step, atol=1e-12)
    # damped: the next predicted step is half the motion
    half = se3_exp(torch.tensor([[0.005, 0.0, 0.01, 0.0, 0.015, 0.0]],
                                dtype=torch.float64))[0].numpy()
    np.testing.assert_allclose(mm.predict(), step @ step @ half, atol=1e-9)
