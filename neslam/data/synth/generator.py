"""``generate``: a seeded synthetic RGB-D sequence of a room, written in TUM layout."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from neslam.data.synth.camera_path import camera_path
from neslam.data.synth.noise import add_depth_noise, noise_params
from neslam.data.synth.render import Renderer
from neslam.data.synth.scene import build_room
from neslam.data.synth.writer import (
    DEPTH_SCALE,
    atomic_folder,
    check_target,
    write_color_png,
    write_depth_png,
    write_intrinsics,
    write_json,
    write_list,
)
from neslam.data.trajectory import write_tum_trajectory
from neslam.errors import ConfigError
from neslam.geometry import preset
from neslam.logs import progress_bar

FPS = 30.0
TIME_OFFSET = 1_600_000_000.0  # a plausible Unix time, like the TUM stamps
SCENES = ("room",)


def default_photo_dir() -> Path:
    """TUM fr1/rpy colour frames used as poster textures when present (CC BY 4.0): those of
    ``$NESLAM_TUM_RPY``, else of ``../shared/data/tum_fr1_rpy_200`` from the working
    directory (where a checkout's root has the sample, as the shipped configs assume)."""
    root = os.environ.get("NESLAM_TUM_RPY")
    if root:
        return Path(root) / "rgb"
    return Path("..") / "shared" / "data" / "tum_fr1_rpy_200" / "rgb"


def _check_int(field: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ConfigError(field, f"must be an integer >= {minimum}, got {value!r}")
    return int(value)


def timestamps(n_frames: int) -> np.ndarray:
    """``(N,)`` frame times ``offset + i / 30``, rounded to the microseconds files carry."""
    return np.round(TIME_OFFSET + np.arange(n_frames) / FPS, 6)


def generate(out_dir, n_frames: int = 100, width: int = 320, height: int = 240, seed: int = 0,
             noise: str = "default", scene: str = "room", *, noise_scale: float = 1.0,
             overwrite: bool = False, photo_dir="auto", progress: bool = True) -> Path:
    """Render a seeded room sequence into ``out_dir`` (TUM layout) and return its path.

    Writes ``rgb/``, ``depth/`` (noisy), ``depth_clean/``, ``rgb.txt``, ``depth.txt``,
    ``depth_clean.txt``, ``groundtruth.txt`` (camera-to-world, OpenCV frame), ``intrinsics.json``,
    ``mesh.ply`` (world frame, metres) and ``meta.json``. Every file except the timings in
    ``meta.json`` is a pure function of the arguments (and of whether ``photo_dir`` exists:
    ``"auto"`` crops textures from the TUM sample's frames if present, ``None`` never does).
    """
    n_frames = _check_int("frames", n_frames, 1)
    width, height = _check_int("width", width, 16), _check_int("height", height, 16)
    seed = _check_int("seed", seed, 0)
    if scene not in SCENES:
        raise ConfigError("scene", f"unknown scene '{scene}', known: {list(SCENES)}")
    params = noise_params(noise, noise_scale)
    out_dir = Path(out_dir)
    check_target(out_dir, overwrite)
    photos = default_photo_dir() if photo_dir == "auto" else photo_dir

    t0 = time.perf_counter()
    room = build_room(seed, photos)
    intr = preset("tum_fr1").without_distortion().resize(width, height)
    render = Renderer(room, intr)
    poses = camera_path(n_frames, np.random.default_rng([seed, 1]), room.room_min,
                        room.room_max)
    stamps = timestamps(n_frames)
    names = [f"{t:.6f}.png" for t in stamps]
    timing = {"build_s": time.perf_counter() - t0, "render_s": 0.0, "noise_s": 0.0,
              "write_s": 0.0}
    misses = dropped = 0
    d_min, d_max = np.inf, 0.0

    with atomic_folder(out_dir, overwrite) as tmp:
        for sub in ("rgb", "depth", "depth_clean"):
            (tmp / sub).mkdir()
        for i in progress_bar(range(n_frames), desc="synth", unit="frame", disable=not progress):
            t = time.perf_counter()
            r = render(poses[i])
            t1 = time.perf_counter()
            noisy = add_depth_noise(r["depth"], np.random.default_rng([seed, 2, i]), params)
            t2 = time.perf_counter()
            write_color_png(tmp / "rgb" / names[i], r["color"])
            write_depth_png(tmp / "depth" / names[i], noisy)
            write_depth_png(tmp / "depth_clean" / names[i], r["depth"])
            timing["render_s"] += t1 - t
            timing["noise_s"] += t2 - t1
            timing["write_s"] += time.perf_counter() - t2
            hit = r["depth"] > 0
            misses += int((~hit).sum())
            dropped += int((hit & (noisy == 0)).sum())
            d_min = min(d_min, float(r["depth"][hit].min(initial=np.inf)))
            d_max = max(d_max, float(r["depth"].max()))

        t = time.perf_counter()
        for sub, header in (("rgb", "color images"), ("depth", "depth maps (noisy)"),
                            ("depth_clean", "depth maps (noise-free)")):
            write_list(tmp / f"{sub}.txt", f"{header}, neslam synth seed {seed}", stamps,
                       [f"{sub}/{n}" for n in names])
        write_tum_trajectory(tmp / "groundtruth.txt", stamps, poses)
        write_intrinsics(tmp / "intrinsics.json", intr)
        room.mesh.export(tmp / "mesh.ply")
        timing["write_s"] += time.perf_counter() - t
        timing["total_s"] = time.perf_counter() - t0
        timing["per_frame_ms"] = 1000 * (timing["render_s"] + timing["noise_s"]
                                         + timing["write_s"]) / n_frames
        n_px = n_frames * width * height
        write_json(tmp / "meta.json", {
            "generator": "neslam.data.synth", "format_version": 1, "seed": seed,
            "scene": scene, "n_frames": n_frames, "width": width, "height": height, "fps": FPS,
            "timestamp_offset": TIME_OFFSET, "depth_scale": DEPTH_SCALE,
            "noise": {"preset": noise, "noise_scale": float(noise_scale),
                      "params": params.to_dict()},
            "textures": {"source": room.texture_source,
                         "photo_dir": None if photos is None else str(photos)},
            "ray_backend": render.backend,
            "room": {**room.info, "min": room.room_min.tolist(), "max": room.room_max.tolist(),
                     "n_faces": len(room.mesh.faces)},
            "stats": {"ray_miss_fraction": misses / n_px, "noisy_dropped_fraction": dropped / n_px,
                      "depth_min": d_min, "depth_max": d_max},
            "timings": timing,
        })
    return out_dir
