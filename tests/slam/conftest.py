"""Shared fixtures of the SLAM tests: one tiny synthetic room, fast configs, and a map fitted
to its first frame (mapper, tracker and bundle-adjustment tests)."""

import math
import shutil

import pytest
import torch

from neslam.data import open_dataset
from neslam.geometry import pose_inverse, se3_log
from neslam.render import render_image
from neslam.slam import NeSLAM
from neslam.slam.config import SMOKE_OVERRIDES, load_config
from neslam.slam.keyframes import frame_points
from neslam.slam.mapper import Mapper

FAST = list(SMOKE_OVERRIDES)


@pytest.fixture(scope="session")
def tiny_room(tmp_path_factory):
    """8 frames, 80x60, default noise: a TUM-layout synthetic room with GT mesh."""
    from neslam.data.synth import generate

    return generate(tmp_path_factory.mktemp("synth") / "room", n_frames=8, width=80, height=60,
                    seed=0, noise="default", photo_dir=None, progress=False)


@pytest.fixture(scope="session")
def fast_cfg():
    def make(*extra):
        return load_config(None, FAST + list(extra))

    return make


@pytest.fixture(scope="session")
def fast_overrides():
    return list(FAST)


@pytest.fixture(scope="session")
def chromium_path():
    """The headless browser of the page tests, or None where it is not installed."""
    return next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome")
                 if shutil.which(n)), None)


@pytest.fixture(scope="session")
def chromium(chromium_path):
    if chromium_path is None:
        pytest.skip("no Chromium here (Debian: apt-get install chromium; .ci/run installs it)")
    return chromium_path


def depth_error_cm(field, kf, frame):
    r = render_image(field, kf.pose, frame.intrinsics, 0.1, 6.0, prior_depth=kf.depth,
                     prior_std=kf.std.clamp(min=0.03), n_strat=8, n_surface=8)
    ref = torch.from_numpy(frame.depth_clean)
    valid = ref > 0
    # median: a few rays through not-yet-fitted grid cells stop early and dominate the mean
    return float((r["depth"][valid] - ref[valid]).abs().median() * 100)


def pose_error(T_a, T_b):
    xi = se3_log((pose_inverse(T_a) @ T_b)[None].double())[0]
    return float(xi[:3].norm()), math.degrees(float(xi[3:].norm()))


@pytest.fixture(scope="session")
def fitted(tiny_room, fast_cfg):
    """A map fitted (GT pose) to frame 0, its depth error before and after."""
    cfg = fast_cfg("mapping.n_pixels=512")
    torch.set_num_threads(1)
    ds = open_dataset(tiny_room)
    slam = NeSLAM(cfg)
    slam.out = None
    slam._gen_kf = torch.Generator().manual_seed(0)
    frame = ds[0]
    kf = slam._prepare(frame, torch.from_numpy(frame.pose))
    field = slam._make_field(frame_points(kf, 2048, slam._gen_kf), kf.pose)
    before = depth_error_cm(field, kf, frame)
    Mapper.from_config(field, cfg, 0).optimize([kf], 60)
    after = depth_error_cm(field, kf, frame)
    return {"cfg": cfg, "ds": ds, "field": field, "kf": kf, "frame": frame, "before": before,
            "after": after}
