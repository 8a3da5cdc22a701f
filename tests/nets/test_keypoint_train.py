"""The keypoint trainer CLI on a toy budget, synthetic shapes and bad configuration."""

import argparse

import numpy as np
import pytest
import torch

from neslam.errors import ConfigError, DataError
from neslam.nets import train_keypoints
from neslam.nets.keypoint_net import KeypointNet
from neslam.nets.synthetic_shapes import PRIMITIVES, points_to_map, sample_batch, sample_shape


def _args(tmp_path, *extra):
    p = argparse.ArgumentParser()
    train_keypoints.add_arguments(p)
    return p.parse_args(["--out", str(tmp_path / "k.pt"), "--threads", "1",
                         "--stage1-iters", "2", "--stage1-batch", "2",
                         "--stage1-size", "32", "32", "--stage2-iters", "1",
                         "--stage2-batch", "1", "--frame-size", "48", "64", "--crop", "32", "32",
                         "--synth-frames", "0", "--ha-homographies", "1", "--width", "0.5",
                         *extra])


@pytest.mark.parametrize("name", PRIMITIVES)
def test_shapes_have_corners_where_drawn(name):
    rng = np.random.default_rng(3)
    img, pts = sample_shape(rng, 120, 160, name, noise=False)
    assert img.shape == (120, 160) and img.dtype == np.float32
    assert 0 <= img.min() and img.max() <= 1
    if name == "ellipses":
        assert len(pts) == 0
        return
    assert len(pts) >= 2
    # a corner is where intensity changes: the 5x5 patch around it is not flat
    for u, v in np.round(pts).astype(int):
        patch = img[max(0, v - 2):v + 3, max(0, u - 2):u + 3]
        assert patch.max() - patch.min() > 0.05


def test_shape_batches_are_seeded():
    a = sample_batch(np.random.default_rng(0), 3, 32, 40)
    b = sample_batch(np.random.default_rng(0), 3, 32, 40)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    m = points_to_map(np.array([[3.2, 4.7], [100, 5]]), 32, 40)
    assert m.sum() == 1 and m[5, 3] == 1


def test_trainer_writes_loadable_weights(tmp_path, tum_root):
    args = _args(tmp_path, "--tum", str(tum_root), "--tum-train", "4")
    assert train_keypoints.main(args) == 0
    net = KeypointNet.load(tmp_path / "k.pt")
    assert net.meta["stage2_frames"] == 1
    assert (tmp_path / "k.train.json").is_file()


def test_trainer_bad_config(tmp_path):
    with pytest.raises(ConfigError, match="crop"):
        train_keypoints.main(_args(tmp_path, "--crop", "30", "32"))
    with pytest.raises(ConfigError, match="stage1_iters"):
        train_keypoints.main(_args(tmp_path, "--stage1-iters", "-1"))
    with pytest.raises(DataError):
        train_keypoints.main(_args(tmp_path, "--tum", str(tmp_path / "none")))
    assert not (tmp_path / "k.pt").exists()
