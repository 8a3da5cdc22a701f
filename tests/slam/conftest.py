"""Shared fixtures of the SLAM tests: one tiny synthetic room and fast configs."""

import shutil

import pytest

from neslam.slam.config import load_config

FAST = [
    "render.n_strat=8", "render.n_surface=8", "tracking.n_strat=4", "tracking.n_surface=8",
    "tracking.n_pixels=128", "tracking.iters=3", "mapping.n_pixels=256", "mapping.iters=3",
    "mapping.first_iters=10", "mapping.every=2", "mapping.keyframe_every=2",
    "mapping.sdf_rays=256", "mapping.eikonal_points=64", "output.n_renders=1",
    "output.render_chunk=8192", "mesh.voxel=0.12", "threads=1", "output.eval_views=4",
    "output.mesh_views=1", "output.report=false", "mapping.final_iters=0.5",
    "mapping.final_pixels=256",
]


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
