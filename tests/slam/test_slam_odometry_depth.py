"""tracking.odometry_depth: the odometry prior reads the depth prior's D or the sensor's."""

import numpy as np

from neslam.data import open_dataset
from neslam.data.trajectory import read_tum_trajectory
from neslam.slam import NeSLAM
from neslam.slam.priors import SensorDepthPrior


def _trajectory(tiny_room, fast_cfg, tmp_path, *extra):
    cfg = fast_cfg("tracking.motion_prior=odometry", *extra)
    NeSLAM(cfg).run(open_dataset(tiny_room, max_frames=5), tmp_path, overwrite=True)
    return read_tum_trajectory(tmp_path / "trajectory.txt")[1]


def test_with_the_sensor_prior_both_read_the_same_depth(tiny_room, fast_cfg, tmp_path):
    # the sensor prior's D is the sensor depth: the run is the same to the last bit
    a = _trajectory(tiny_room, fast_cfg, tmp_path / "a", "tracking.odometry_depth=sensor")
    b = _trajectory(tiny_room, fast_cfg, tmp_path / "b", "tracking.odometry_depth=prior")
    assert np.array_equal(a, b)


class Scaled(SensorDepthPrior):
    """D 20 % deeper than the sensor measured (module level: checkpoints pickle the prior)."""

    def __call__(self, frame):
        d, s = super().__call__(frame)
        return d * 1.2, s


def test_a_scaled_d_scales_the_odometry_that_reads_it(tiny_room, fast_cfg, tmp_path):
    cfg = fast_cfg("tracking.motion_prior=odometry", "tracking.iters=0")
    runs = {}
    for od in ("sensor", "prior"):
        cfg.tracking.odometry_depth = od
        NeSLAM(cfg, depth_prior=Scaled()).run(open_dataset(tiny_room, max_frames=4),
                                               tmp_path / od, overwrite=True)
        runs[od] = read_tum_trajectory(tmp_path / od / "trajectory.txt")[1]
    # odometry alone (no tracking steps): a scaled depth scales the translation it finds
    step = {k: np.linalg.norm(v[-1, :3, 3] - v[0, :3, 3]) for k, v in runs.items()}
    assert step["prior"] > 1.1 * step["sensor"]
