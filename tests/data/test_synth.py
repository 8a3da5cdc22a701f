"""``neslam.data.synth.generate``: layout contract, determinism, atomic writes, errors, CLI."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import trimesh

from neslam.data.synth import generate
from neslam.data.synth.noise import kinect_std
from neslam.data.trajectory import read_tum_trajectory
from neslam.errors import ConfigError, DataError
from neslam.geometry import (
    Intrinsics,
    depth_consistency,
    depth_to_world_points,
    relative_pose,
    warp_frame_depth,
)

SMALL = dict(n_frames=4, width=64, height=48, photo_dir=None, progress=False)
FILES = ["rgb.txt", "depth.txt", "depth_clean.txt", "groundtruth.txt", "intrinsics.json",
         "mesh.ply", "meta.json"]


def _tree(root: Path) -> dict[str, bytes]:
    """Every file's bytes, with the run-dependent timings dropped from meta.json."""
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_file():
            data = p.read_bytes()
            if p.name == "meta.json":
                meta = json.loads(data)
                meta.pop("timings")
                data = json.dumps(meta, sort_keys=True).encode()
            out[str(p.relative_to(root))] = data
    return out


def _list(path: Path) -> list[tuple[str, str]]:
    rows = [ln.split() for ln in path.read_text().splitlines() if not ln.startswith("#")]
    return [(r[0], r[1]) for r in rows]


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("synth") / "room", seed=5, **SMALL)


def test_layout_follows_contract(scene_dir):
    for name in FILES:
        assert (scene_dir / name).is_file(), name
    rgb, dep, cln = (_list(scene_dir / f) for f in ("rgb.txt", "depth.txt", "depth_clean.txt"))
    stamps, poses = read_tum_trajectory(scene_dir / "groundtruth.txt")
    assert len(rgb) == len(dep) == len(cln) == len(stamps) == 4
    assert [r[0] for r in rgb] == [d[0] for d in dep] == [c[0] for c in cln] == \
        [f"{t:.6f}" for t in stamps]
    assert np.allclose(np.diff(stamps), 1 / 30, atol=2e-6)
    residuals = []
    for (_, f_rgb), (_, f_d), (_, f_c) in zip(rgb, dep, cln):
        color = cv2.imread(str(scene_dir / f_rgb), cv2.IMREAD_UNCHANGED)
        depth = cv2.imread(str(scene_dir / f_d), cv2.IMREAD_UNCHANGED)
        clean = cv2.imread(str(scene_dir / f_c), cv2.IMREAD_UNCHANGED)
        assert color.shape == (48, 64, 3) and color.dtype == np.uint8
        assert depth.dtype == clean.dtype == np.uint16 and depth.shape == (48, 64)
        assert (clean > 0).all()  # closed room: every ray hits
        z, zc = depth / 5000.0, clean / 5000.0
        valid = z > 0
        assert 0.0 < 1 - valid.mean() < 0.5
        # Noisy depth stays within 5 sigma of the clean depth (+ PNG quantisation).
        assert (np.abs(z - zc)[valid] < 5 * kinect_std(zc[valid]) + 2e-4).all()
        residuals.append((z - zc)[valid] / kinect_std(zc[valid]))
    # The written noise follows the Kinect model: unit std once normalised.
    assert abs(np.concatenate(residuals).std() - 1) < 0.05
    intr = json.loads((scene_dir / "intrinsics.json").read_text())
    assert {"fx", "fy", "cx", "cy", "width", "height", "dist"} <= set(intr)
    assert (intr["width"], intr["height"], intr["dist"]) == (64, 48, [])
    meta = json.loads((scene_dir / "meta.json").read_text())
    assert meta["seed"] == 5 and meta["noise"]["preset"] == "default"
    assert meta["ray_backend"] == "embree" and meta["textures"]["source"] == "procedural"
    assert meta["timings"]["total_s"] > 0


def test_gt_mesh_agrees_with_clean_depth(scene_dir):
    """Clean depth back-projected with the GT pose lies on mesh.ply."""
    mesh = trimesh.load(scene_dir / "mesh.ply", process=False)
    intr = Intrinsics(**{k: v for k, v in json.loads(
        (scene_dir / "intrinsics.json").read_text()).items() if k != "depth_scale"})
    _, poses = read_tum_trajectory(scene_dir / "groundtruth.txt")
    _, f = _list(scene_dir / "depth_clean.txt")[2]
    depth = cv2.imread(str(scene_dir / f), cv2.IMREAD_UNCHANGED) / 5000.0
    pts = depth_to_world_points(torch.from_numpy(depth)[None, None], intr.matrix_tensor(
        dtype=torch.float64)[None], torch.from_numpy(poses[2])[None])[0].numpy()
    _, dist, _ = trimesh.proximity.closest_point(mesh, pts[::7])
    assert np.median(dist) < 2e-4 and np.quantile(dist, 0.95) < 2e-3


def test_loader_reads_scene(scene_dir):
    from neslam.data import TUMDataset, open_dataset

    ds = open_dataset(scene_dir)
    assert isinstance(ds, TUMDataset) and len(ds) == 4
    _, poses = read_tum_trajectory(scene_dir / "groundtruth.txt")
    frame = ds[1]
    assert frame.depth_clean is not None and frame.color.shape == (48, 64, 3)
    assert np.allclose(frame.pose, poses[1], atol=1e-6)
    assert np.allclose(ds.gt_poses(), poses, atol=1e-6)
    # Clean depth of frame 0, moved by the GT poses the loader returns, matches frame 3's.
    f0, f3 = ds[0], ds[3]
    d0 = torch.from_numpy(f0.depth_clean).double()[None, None]
    d3 = torch.from_numpy(f3.depth_clean).double()[None, None]
    T_30 = relative_pose(torch.from_numpy(f3.pose), torch.from_numpy(f0.pose))[None]
    K = f0.intrinsics.matrix_tensor(dtype=torch.float64)
    ok = depth_consistency(d0, d3, T_30, K, abs_thresh=0.02, rel_thresh=0.02)
    _, inside = warp_frame_depth(d3, d0, T_30, K)
    assert inside.sum() > 0.5 * inside.numel() and ok.sum() > 0.9 * inside.sum()


def test_same_seed_same_bytes_other_seed_other_scene(tmp_path, scene_dir):
    again = generate(tmp_path / "again", seed=5, **SMALL)
    assert _tree(again) == _tree(scene_dir)
    other = _tree(generate(tmp_path / "other", seed=6, **SMALL))
    mine = _tree(scene_dir)
    assert other["mesh.ply"] != mine["mesh.ply"]
    assert all(other[k] != mine[k] for k in mine if k.startswith("rgb/"))


def test_photo_textures_when_available(tmp_path, tum_root):
    kw = {**SMALL, "photo_dir": tum_root / "rgb", "n_frames": 2}
    a = generate(tmp_path / "a", seed=1, **kw)
    meta = json.loads((a / "meta.json").read_text())
    assert meta["textures"]["source"] == "photos"
    assert _tree(generate(tmp_path / "b", seed=1, **kw)) == _tree(a)
    missing = generate(tmp_path / "c", seed=1, **{**kw, "photo_dir": tmp_path / "nope"})
    assert json.loads((missing / "meta.json").read_text())["textures"]["source"] == "procedural"


def test_corrupt_photo_is_named(tmp_path):
    photos = tmp_path / "photos"
    photos.mkdir()
    (photos / "broken.png").write_bytes(b"not a png")
    with pytest.raises(DataError, match="broken.png"):
        generate(tmp_path / "out", **{**SMALL, "photo_dir": photos})
    assert not (tmp_path / "out").exists()


def test_noise_presets_change_only_noisy_depth(tmp_path):
    kw = {**SMALL, "n_frames": 2}
    none = _tree(generate(tmp_path / "none", noise="none", **kw))
    heavy = _tree(generate(tmp_path / "heavy", noise="heavy", noise_scale=2.0, **kw))
    for k in none:
        if k.startswith(("rgb/", "depth_clean/")) or k == "mesh.ply":
            assert none[k] == heavy[k]
        elif k.startswith("depth/"):
            assert none[k] != heavy[k]
            assert none[k] == none[k.replace("depth/", "depth_clean/")]


@pytest.mark.parametrize("kwargs, field", [
    ({"n_frames": 0}, "frames"), ({"width": 8}, "width"), ({"height": 15}, "height"),
    ({"noise": "loud"}, "noise"), ({"noise_scale": -0.5}, "noise_scale"),
    ({"seed": -1}, "seed"), ({"scene": "castle"}, "scene"), ({"n_frames": 2.5}, "frames"),
])
def test_bad_config_raises_before_writing(tmp_path, kwargs, field):
    out = tmp_path / "out"
    with pytest.raises(ConfigError) as e:
        generate(out, **{**SMALL, **kwargs})
    assert e.value.field == field
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_refuses_non_empty_folder_and_overwrites_on_request(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    with pytest.raises(DataError, match="not empty"):
        generate(out, **SMALL)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    generate(out, overwrite=True, **{**SMALL, "n_frames": 1})
    assert not (out / "keep.txt").exists() and (out / "meta.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no temp folders left


def test_output_path_that_is_a_file(tmp_path):
    f = tmp_path / "scene"
    f.write_text("x")
    with pytest.raises(DataError, match="not a folder"):
        generate(f, **SMALL)


def test_failure_leaves_nothing_behind(tmp_path, monkeypatch):
    import neslam.data.synth.generator as gen

    def broken(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(gen, "write_tum_trajectory", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        gen.generate(tmp_path / "out", **SMALL)
    assert list(tmp_path.iterdir()) == []


def test_cli(tmp_path, capsys):
    from neslam.cli import main

    out = tmp_path / "cli"
    assert main(["synth", str(out), "--frames", "2", "--width", "32", "--height", "24",
                 "--seed", "3", "--noise", "heavy", "--noise-scale", "0.5", "--no-photos",
                 "--quiet"]) == 0
    meta = json.loads((out / "meta.json").read_text())
    assert (meta["n_frames"], meta["width"], meta["seed"]) == (2, 32, 3)
    assert meta["noise"]["params"]["noise_scale"] == pytest.approx(1.5)
    assert "wrote 2 frames" in capsys.readouterr().out
    assert main(["synth", str(tmp_path / "bad"), "--frames", "0", "--quiet"]) == 2
    assert "frames" in capsys.readouterr().err
    assert main(["synth", str(out), "--frames", "1", "--quiet"]) == 2  # exists, not empty
