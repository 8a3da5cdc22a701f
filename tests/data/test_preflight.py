"""The pre-flight check: image headers parsed without decoding, against OpenCV's decode."""

import cv2
import numpy as np
import pytest

from neslam.data.preflight import FileCheck, check_files, image_header, preflight
from neslam.errors import DataError

IMAGES = {
    "grey8.png": np.arange(12 * 7, dtype=np.uint8).reshape(7, 12),
    "grey16.png": (np.arange(12 * 7, dtype=np.uint16) * 700).reshape(7, 12),
    "bgr8.png": np.random.default_rng(0).integers(0, 255, (9, 5, 3), dtype=np.uint8),
    "bgra8.png": np.random.default_rng(1).integers(0, 255, (4, 6, 4), dtype=np.uint8),
    "bgr16.png": np.random.default_rng(2).integers(0, 60000, (3, 8, 3)).astype(np.uint16),
    "bgr.jpg": np.random.default_rng(3).integers(0, 255, (17, 23, 3), dtype=np.uint8),
    "grey.jpg": np.random.default_rng(4).integers(0, 255, (11, 13), dtype=np.uint8),
    "bgr.bmp": np.random.default_rng(5).integers(0, 255, (6, 6, 3), dtype=np.uint8),
}


@pytest.mark.parametrize("name", sorted(IMAGES))
def test_header_matches_opencv_decode(tmp_path, name):
    p = tmp_path / name
    assert cv2.imwrite(str(p), IMAGES[name])
    ref = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    h = image_header(p)
    assert (h.width, h.height, h.dtype, h.channels) == (
        ref.shape[1], ref.shape[0], str(ref.dtype), 1 if ref.ndim == 2 else ref.shape[2])


@pytest.mark.parametrize("name", ["grey16.png", "bgr.jpg"])
@pytest.mark.parametrize("keep", [0.2, 0.6, 0.95])
def test_truncated_files_are_caught(tmp_path, name, keep):
    p = tmp_path / name
    cv2.imwrite(str(p), IMAGES[name])
    b = p.read_bytes()
    p.write_bytes(b[: max(int(len(b) * keep), 1)])
    with pytest.raises(DataError, match="truncated|cannot decode"):
        image_header(p)


def test_missing_empty_and_garbage(tmp_path):
    with pytest.raises(DataError, match="not found"):
        image_header(tmp_path / "none.png")
    (tmp_path / "e.png").write_bytes(b"")
    with pytest.raises(DataError, match="empty"):
        image_header(tmp_path / "e.png")
    (tmp_path / "g.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"\0" * 40)
    with pytest.raises(DataError, match="IHDR"):
        image_header(tmp_path / "g.png")


def test_check_files_names_listing_line_and_frame(tmp_path):
    good, d8, small = tmp_path / "c.png", tmp_path / "d8.png", tmp_path / "s.png"
    cv2.imwrite(str(good), np.zeros((6, 8, 3), np.uint8))
    cv2.imwrite(str(d8), np.zeros((6, 8), np.uint8))
    cv2.imwrite(str(small), np.zeros((3, 4), np.uint16))
    lst = tmp_path / "depth.txt"
    problems = check_files([
        FileCheck(good, "colour", (8, 6), lst, 4, 0),
        FileCheck(d8, "depth", (8, 6), lst, 5, 1),
        FileCheck(small, "depth", (8, 6), lst, 6, 2),
        FileCheck(good, "depth", None, None, None, 3),
    ])
    assert len(problems) == 3
    assert problems[0].startswith(f"{lst}:5: ") and "16-bit" in problems[0] and "(frame 1)" in \
        problems[0]
    assert f"{lst}:6: " in problems[1] and "4x3, expected 8x6" in problems[1]
    assert "single-channel" in problems[2] and "(frame 3)" in problems[2]


def test_preflight_reports_every_bad_file_of_a_tum_folder(tmp_path):
    from neslam.data import open_dataset
    from neslam.data.synth import generate

    root = generate(tmp_path / "room", n_frames=8, width=40, height=30, seed=0,
                    photo_dir=None, progress=False)
    assert preflight(open_dataset(root)) == 24  # colour, depth, clean depth
    rgb = [x.split()[1] for x in (root / "rgb.txt").read_text().splitlines()
           if x and not x.startswith("#")]
    (root / rgb[2]).write_bytes((root / rgb[2]).read_bytes()[:100])
    (root / rgb[6]).write_bytes(b"")
    ds = open_dataset(root)
    with pytest.raises(DataError) as e:
        preflight(ds)
    msg = str(e.value)
    assert "2 of 24 files are bad" in msg
    assert "rgb.txt:5:" in msg and "rgb.txt:9:" in msg  # after rgb.txt's 2 comment lines
    assert "(frame 2)" in msg and "(frame 6)" in msg
