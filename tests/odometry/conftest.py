import pytest


@pytest.fixture(scope="module", autouse=True)
def _one_torch_thread(one_torch_thread):
    """Every odometry test module runs with one torch thread (see tests/conftest.py)."""
