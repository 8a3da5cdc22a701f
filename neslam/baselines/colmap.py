"""COLMAP (pycolmap, CPU) structure from motion on the colour frames only.

SIFT extraction with the known pinhole intrinsics, sequential (or exhaustive) matching and
incremental mapping on a subsampled set of frames. Monocular: the trajectory has no metric
scale, so it is scored with Sim(3) alignment; frames COLMAP does not register have no pose,
and the share registered is the headline figure. Any failure is returned as a result with
``extra["failed"]`` set, never raised, so a benchmark table can carry it as a row.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from neslam.baselines.common import TrackResult
from neslam.data.frame import RGBDDataset
from neslam.errors import ConfigError


@dataclass
class ColmapConfig:
    subsample: int = 2  # every n-th frame goes to COLMAP
    max_images: int = 100  # after subsampling; bounds the run time
    matching: str = "sequential"  # sequential | exhaustive
    overlap: int = 10  # sequential matching window
    max_features: int = 2048
    max_runtime: float = 240.0  # s, passed to the mapper
    init_min_tri_angle: float = 16.0  # deg, COLMAP's default; lower for very short clips
    num_threads: int = 2
    seed: int = 0
    keep_workspace: bool = False
    verbose: bool = False

    def validate(self) -> None:
        if self.subsample < 1:
            raise ConfigError("colmap.subsample", f"must be >= 1, got {self.subsample}")
        if self.matching not in ("sequential", "exhaustive"):
            raise ConfigError("colmap.matching", f"must be 'sequential' or 'exhaustive', got "
                              f"'{self.matching}'")
        if self.max_images < 2:
            raise ConfigError("colmap.max_images", f"must be >= 2, got {self.max_images}")


def _failed(name: str, reason: str, n_submitted: int, seconds: float,
            registered: int = 0) -> TrackResult:
    return TrackResult(name, np.zeros(0), np.zeros((0, 4, 4)), np.zeros(0, bool),
                       np.zeros(0), np.zeros(0, int),
                       extra={"failed": reason, "registered": registered,
                              "submitted": n_submitted,
                              "registration_rate": registered / max(n_submitted, 1),
                              "seconds_total_run": seconds, "align": "sim3"})


def _write_images(dataset: RGBDDataset, indices: np.ndarray, folder: Path) -> list[str]:
    names = []
    for i in indices:
        f = dataset[int(i)]
        name = f"{int(i):06d}.png"
        bgr = cv2.cvtColor(np.clip(f.color * 255 + 0.5, 0, 255).astype(np.uint8), cv2.COLOR_RGB2BGR)
        if not cv2.imwrite(str(folder / name), bgr):
            raise OSError(f"could not write {folder / name}")
        names.append(name)
    return names


def run_colmap(dataset: RGBDDataset, cfg: ColmapConfig | None = None, name: str = "colmap",
               workspace: str | Path | None = None) -> TrackResult:
    """Reconstruct the subsampled colour frames; poses of the registered ones.

    ``frame_times`` holds the whole run time spread evenly over the submitted frames, since
    SfM is a batch method.
    """
    cfg = cfg or ColmapConfig()
    cfg.validate()
    t0 = time.perf_counter()
    indices = np.arange(0, len(dataset), cfg.subsample)[: cfg.max_images]
    try:
        import pycolmap
    except ImportError as e:  # pragma: no cover - pycolmap is a dependency
        return _failed(name, f"pycolmap not importable ({e})", len(indices), 0.0)
    if len(indices) < 2:
        return _failed(name, f"only {len(indices)} frame(s) to reconstruct", len(indices), 0.0)
    tmp = Path(tempfile.mkdtemp(prefix="colmap_", dir=workspace))
    try:
        img_dir = tmp / "images"
        img_dir.mkdir()
        names = _write_images(dataset, indices, img_dir)
        intr = dataset.intrinsics
        db = tmp / "database.db"
        pycolmap.set_random_seed(cfg.seed)
        if not cfg.verbose:
            pycolmap.logging.minloglevel = 2  # glog: errors only
        reader = pycolmap.ImageReaderOptions(
            camera_model="PINHOLE", camera_params=f"{intr.fx},{intr.fy},{intr.cx},{intr.cy}")
        extraction = pycolmap.FeatureExtractionOptions(num_threads=cfg.num_threads)
        extraction.sift.max_num_features = cfg.max_features
        pycolmap.extract_features(db, img_dir, image_names=names,
                                  camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                                  extraction_options=extraction, device=pycolmap.Device.cpu)
        matching = pycolmap.FeatureMatchingOptions(num_threads=cfg.num_threads)
        if cfg.matching == "exhaustive":
            pycolmap.match_exhaustive(db, matching_options=matching, device=pycolmap.Device.cpu)
        else:
            pairing = pycolmap.SequentialPairingOptions(overlap=cfg.overlap)
            pycolmap.match_sequential(db, matching_options=matching, pairing_options=pairing,
                                      device=pycolmap.Device.cpu)
        opts = pycolmap.IncrementalPipelineOptions(
            num_threads=cfg.num_threads, random_seed=cfg.seed, multiple_models=False,
            max_runtime_seconds=int(cfg.max_runtime), ba_refine_focal_length=False,
            ba_refine_principal_point=False, ba_refine_extra_params=False)
        opts.mapper.init_min_tri_angle = cfg.init_min_tri_angle
        out = tmp / "sparse"
        out.mkdir()
        recs = pycolmap.incremental_mapping(db, img_dir, out, options=opts)
        seconds = time.perf_counter() - t0
        if not recs:
            return _failed(name, "no initial image pair could be reconstructed", len(indices),
                           seconds)
        rec = max(recs.values(), key=lambda r: r.num_reg_images())
        by_name = {n: int(i) for n, i in zip(names, indices)}
        rows = []
        for img in rec.images.values():
            if not img.has_pose:
                continue
            T_cw = np.eye(4)
            T_cw[:3, :] = img.cam_from_world().matrix()
            rows.append((by_name[img.name], np.linalg.inv(T_cw)))
    except Exception as e:  # COLMAP failing is a result, not a crash of the caller
        return _failed(name, f"{type(e).__name__}: {e}", len(indices), time.perf_counter() - t0)
    finally:
        if not cfg.keep_workspace:
            shutil.rmtree(tmp, ignore_errors=True)
    if len(rows) < 3:
        return _failed(name, f"only {len(rows)} frame(s) registered (too little parallax?)",
                       len(indices), seconds, registered=len(rows))
    rows.sort(key=lambda r: r[0])
    idx = np.array([r[0] for r in rows])
    stamps = dataset.timestamps()[idx]
    return TrackResult(
        name=name, timestamps=stamps, poses=np.stack([r[1] for r in rows]),
        lost=np.zeros(len(rows), bool),
        frame_times=np.full(len(indices), seconds / len(indices)), indices=idx,
        extra={"registered": len(rows), "submitted": int(len(indices)),
               "registration_rate": len(rows) / len(indices), "failed": None,
               "seconds_total_run": seconds, "align": "sim3"})
