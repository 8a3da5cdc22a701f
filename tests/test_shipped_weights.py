"""Every weight file neslam ships is there, small, and documented: a missing one fails the
suite (the tests of each net then fail too, instead of skipping)."""

from pathlib import Path

import pytest

WEIGHTS = Path(__file__).resolve().parents[1] / "neslam" / "weights"
SHIPPED = ["geometry_decoders.pt", "geometry_decoders_occupancy.pt", "keypoint_net.pt",
           "depth_completion.pt"]


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_weight_file_is_there_small_and_documented(name):
    path = WEIGHTS / name
    assert path.is_file(), f"shipped weights missing: {path}"
    assert 0 < path.stat().st_size < 2_000_000, path
    doc = WEIGHTS / (name.replace("_occupancy", "").rsplit(".", 1)[0] + ".md")
    assert doc.is_file() and "train" in doc.read_text(), doc  # the command that made it
