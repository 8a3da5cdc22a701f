import os
from pathlib import Path

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parents[1]


def tum_rpy_root() -> Path:
    env = os.environ.get("NESLAM_TUM_RPY")
    if env:
        return Path(env)
    return REPO.parent / "shared" / "data" / "tum_fr1_rpy_200"


@pytest.fixture
def tum_root() -> Path:
    root = tum_rpy_root()
    if not (root / "rgb.txt").is_file():
        pytest.skip(f"TUM fr1/rpy sample not found at {root}")
    return root


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
    np.random.seed(0)


@pytest.fixture(scope="module")
def one_torch_thread():
    """Small torch ops are 10-20x slower with 2 threads than 1 on a busy 2-core machine."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def synth_small(tmp_path_factory):
    """20 frames of the synthetic room at 320x240, default noise (generated once; the
    baseline and odometry trackers' tests)."""
    from neslam.data.synth import generate

    return generate(tmp_path_factory.mktemp("synth") / "room", n_frames=20, width=320,
                    height=240, seed=0, progress=False)


@pytest.fixture(scope="session")
def small_dataset(synth_small):
    """The sequence loaded once into memory (each test would otherwise re-read the PNGs)."""
    from neslam.data import open_dataset
    from tests.baselines.conftest import FrameList

    ds = open_dataset(synth_small)
    return FrameList(list(ds), ds.root, ds.intrinsics, ds.gt_poses(), ds.timestamps())
