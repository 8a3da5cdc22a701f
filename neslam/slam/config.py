"""SLAM configuration: dataclass defaults, YAML on top, ``--set a.b=c`` overrides on top of that.

Every value is checked once, in :meth:`SLAMConfig.validate`, so that a typo or an out-of-range
number fails before a run starts, with a :class:`~neslam.errors.ConfigError` naming the field
(``mapping.iters``, not "bad value").
"""

from __future__ import annotations

import copy
import dataclasses
import math
import types
import typing
from dataclasses import dataclass
from dataclasses import field as dc_field
from pathlib import Path

import yaml

from neslam.errors import ConfigError
from neslam.field.config import FieldConfig
from neslam.knobs import check_knobs, knob

DATASET_KINDS = ("auto", "tum", "replica", "scannet", "synthetic")

# Overrides that make a run of a few tiny frames take seconds: the smoke runs of the tests and
# of benchmarks/bad_input.py (a code path check, not a quality setting).
SMOKE_OVERRIDES = (
    "render.n_strat=8", "render.n_surface=8", "tracking.n_strat=4", "tracking.n_surface=8",
    "tracking.n_pixels=128", "tracking.iters=3", "mapping.n_pixels=256", "mapping.iters=3",
    "mapping.first_iters=10", "mapping.every=2", "mapping.keyframe_every=2",
    "mapping.sdf_rays=256", "mapping.eikonal_points=64", "output.n_renders=1",
    "output.render_chunk=8192", "mesh.voxel=0.12", "threads=1", "output.eval_views=4",
    "output.mesh_views=1", "output.report=false", "mapping.final_iters=0.5",
    "mapping.final_pixels=256",
)


@dataclass
class RenderConfig:
    near: float = knob(0.1, "near plane of every ray", unit="m", lo=1e-4, hi=100)
    far: float = knob(6.0, "far plane of every ray", unit="m", lo="near", hi=1000, lo_open=True)
    n_strat: int = knob(32, "stratified samples per mapping / render ray", lo=0, hi=1024)
    n_surface: int = knob(
        16, "surface samples per ray, drawn from N(D, S^2) of the depth prior", lo=0, hi=1024)
    surface_std_min: float = knob(
        0.03, "floor on S when drawing surface samples: a young map's surface lies farther off "
        "than the sensor noise", unit="m", lo=0, hi=10)


@dataclass
class PriorConfig:
    """Depth prior (D, S) given to the sampler and the depth losses."""

    kind: str = knob(
        "sensor", "depth prior (D, S): raw depth + sensor noise model, constant S, or the depth "
        "completion net", choices=("sensor", "constant", "learned"))
    sensor_a: float = knob(
        0.0012, "a of the sensor model S = scale (a + b (z - z0)^2) (Nguyen et al. 2012)",
        unit="m", lo=0, hi=10)
    sensor_b: float = knob(0.0019, "b of the sensor model", unit="m", lo=0, hi=10)
    sensor_z0: float = knob(0.4, "z0 of the sensor model", unit="m", lo=0, hi=10)
    scale: float = knob(1.0, "scale of the sensor model's S", lo=0, hi=100, lo_open=True)
    floor: float = knob(
        0.01, "lower bound on S: keeps the NLL loss and the sampling well conditioned",
        unit="m", lo=0, hi=10, lo_open=True)
    constant: float = knob(0.02, "S of the constant prior", unit="m", lo=0, hi=10, lo_open=True)
    weights: str = knob(
        "", "learned prior: depth completion weight file; empty = the shipped file")
    fill_holes: bool = knob(
        True, "learned prior: D in the sensor's holes too (dense, the paper), or only where "
        "the sensor measured (denoising alone)")
    online: bool = knob(
        False, "learned prior: one Adam step of the net per keyframe against the map's rendered "
        "depth (the paper's online update)")
    online_lr: float = knob(1e-5, "Adam lr of the online update", lo=0, hi=1)
    online_rays: int = knob(
        1024, "pixels rendered as the online update's target", lo=1, hi=10_000_000)


@dataclass
class TrackingConfig:
    iters: int = knob(8, "optimisation steps per tracked frame", lo=0, hi=10_000)
    n_pixels: int = knob(384, "random pixels per step (random selector)", lo=1, hi=1_000_000)
    n_strat: int = knob(
        8, "stratified samples per tracking ray (the depth prior places the surface samples)",
        lo=0, hi=1024)
    n_surface: int = knob(16, "surface samples per tracking ray", lo=0, hi=1024)
    lr: float = knob(
        1e-3, "Adam lr of the pose (right se(3) increments: a unit step is ~1 m / 1 rad)",
        lo=0, hi=1, lo_open=True)
    color_weight: float = knob(0.15, "lambda_1: colour loss weight (Sec. IV-A)", lo=0, hi=100)
    edge: int = knob(
        8, "image border ignored (undistortion and depth-edge artefacts)", unit="px", lo=0, hi=1000)
    max_loss_ratio: float = knob(
        3.0, "a pose is rejected when the loss ends above this multiple of its start", lo=1, hi=1e6)
    max_translation: float = knob(
        0.15, "a pose (or odometry guess) farther than this from its guess is a jump, rejected",
        unit="m", lo=0, hi=100, lo_open=True)
    max_rotation_deg: float = knob(
        15.0, "rotation jump limit, as max_translation", unit="deg", lo=0, hi=180, lo_open=True)
    min_valid_pixels: int = knob(
        30, "fewer valid depth pixels: colour-only tracking", lo=1, hi=1_000_000)
    lr_decay: float = knob(
        1.0, "lr of the last step as a fraction of the first (geometric decay)",
        lo=0, hi=1, lo_open=True)
    lr_trans_ratio: float = knob(
        1.0, "translation step per rotation step of the pose lr", lo=0, hi=100, lo_open=True)
    average_iters: int = knob(
        0, "keep the tangent-space mean of the last N iterates; 0 = the last iterate",
        lo=0, hi="iters")
    keypoint_solver: str = knob(
        "adam", "solver of keypoint-tracked frames: Adam, or IRLS Gauss-Newton "
        "(neslam.slam.gauss_newton)", choices=("adam", "gauss_newton"))
    gn_iters: int = knob(3, "Gauss-Newton steps per frame", lo=0, hi=1000)
    gn_damping: float = knob(
        3.0, "Levenberg-Marquardt damping of the Gauss-Newton steps", lo=0, hi=1e6)
    gn_max_step_m: float = knob(
        0.02, "largest translation of one Gauss-Newton step", unit="m", lo=0, hi=10, lo_open=True)
    gn_max_step_deg: float = knob(
        1.0, "largest rotation of one Gauss-Newton step", unit="deg", lo=0, hi=180, lo_open=True)
    motion_prior: str = knob(
        "velocity", "where each frame's optimisation starts: constant velocity, or OpenCV RGB-D "
        "odometry checked against it", choices=("velocity", "odometry"))
    odometry_points: float = knob(
        1.0, "share of the valid pixels the odometry prior uses (OpenCV's default 0.07)",
        lo=0, hi=1, lo_open=True)
    odometry_depth: str = knob(
        "prior", "the depth the odometry prior reads: the depth prior's D (the net's denoised "
        "depth with prior.kind=learned; the sensor's with the sensor prior) or the sensor's",
        choices=("prior", "sensor"))
    # --- keypoint tracking (Sec. III-D/E) ---------------------------------------------------
    selector: str = knob(
        "random", "tracking pixels: random valid-depth pixels, or the keypoint net's detections "
        "with patch and ICP losses", choices=("random", "keypoints"))
    keypoint_lr_scale: float = knob(
        1.0, "keypoint-tracked frames use lr x this", lo=0, hi=100, lo_open=True)
    n_keypoints: int = knob(
        32, "keypoints tracked per frame (x patch_size^2 rays)", lo=1, hi=100_000)
    min_keypoints: int = knob(
        12, "fewer detected: random pixels fill up (logged)", lo=0, hi="n_keypoints")
    keypoint_threshold: float = knob(0.005, "detector score threshold", lo=0, hi=1)
    keypoint_nms: int = knob(
        3, "non-maximum suppression radius of the detector", unit="px", lo=0, hi=100)
    patch_loss: bool = knob(True, "3x3 patch per keypoint; false = its centre pixel only")
    keypoint_max_depth_step: float = knob(
        0.0, "skip keypoints whose patch spans a larger depth step; 0 = off",
        unit="m", lo=0, hi=100)
    keypoint_grid: int = knob(
        0, "best keypoint of each cell of a grid x grid split first; 0 = by score only",
        lo=0, hi=1000)
    patch_size: int = knob(3, "side of the square patch per keypoint (odd)", unit="px", lo=1, hi=15)
    depth_weight: float = knob(
        0.35, "lambda_pD: patch depth L1 weight (keypoint mode)", lo=0, hi=100)
    icp_weight: float = knob(
        0.2, "lambda_2: keypoint ICP loss weight; 0 = off (the w/o ICP ablation)", lo=0, hi=100)
    icp_keypoints: int = knob(150, "detections per frame the ICP pairs come from", lo=1, hi=100_000)
    icp_radius: float = knob(
        8.0, "search radius for a projected keypoint's pair (best descriptor within it); 0 = "
        "nearest", unit="px", lo=0, hi=10_000)
    icp_max_px: float = knob(
        24.0, "ICP pairs farther apart are outliers", unit="px", lo=0, hi=10_000, lo_open=True)
    icp_trim: float = knob(
        0.5, "share of ICP pairs kept (smallest errors)", lo=0, hi=1, lo_open=True)
    icp_keyframes: int = knob(
        3, "keyframes besides the previous frame whose keypoints enter the ICP loss", lo=0, hi=1000)
    init_from_keypoints: bool = knob(
        True, "keypoint mode: start from a RANSAC fit of the matched keypoints where odometry did "
        "not succeed")
    init_method: str = knob(
        "rigid", "that fit: 3-D to 3-D rigid (RANSAC + Umeyama) or 3-D to 2-D PnP",
        choices=("pnp", "rigid"))
    init_min_inliers: int = knob(15, "inliers the fit needs", lo=3, hi=100_000)
    init_threshold: float = knob(
        0.02, "inlier distance of the rigid fit", unit="m", lo=0, hi=10, lo_open=True)
    init_px: float = knob(
        3.0, "inlier reprojection error of the PnP fit", unit="px", lo=0, hi=1000, lo_open=True)
    icp_min_similarity: float = knob(
        0.3, "descriptor cosine an ICP pair must reach; -1 = no check", lo=-1, hi=1)


@dataclass
class RefineConfig:
    """NeRF-based self-supervised refinement of the keypoint net (Sec. III-D), keypoint mode."""

    enabled: bool = knob(
        True, "self-supervised refinement of the keypoint net on views rendered from the map "
        "(Sec. III-D)")
    every: int = knob(6, "refine on every k-th keyframe", lo=1, hi=10_000)
    views: int = knob(1, "virtual views rendered per refinement", lo=1, hi=100)
    steps: int = knob(3, "detector updates per refinement", lo=0, hi=10_000)
    lr: float = knob(3e-4, "Adam lr of the refinement", lo=0, hi=1)
    rot_deg: float = knob(
        5.0, "rotation of the virtual views from the keyframe", unit="deg", lo=0, hi=90)
    trans_m: float = knob(
        0.05, "translation of the virtual views from the keyframe", unit="m", lo=0, hi=10)
    scale: float = knob(
        0.5, "virtual views are rendered at this fraction of the frame size",
        lo=0, hi=1, lo_open=True)
    render_passes: int = knob(2, "coarse-to-fine render passes of a virtual view", lo=1, hi=10)
    warped_prior: bool = knob(
        True, "the keyframe's depth warped into each virtual view guides its render")
    train: str = knob(
        "detector", "what refinement trains: the detector head, or the encoder too",
        choices=("detector", "all"))


@dataclass
class MappingConfig:
    every: int = knob(5, "map every k-th frame", lo=1, hi=10_000)
    iters: int = knob(15, "mapping iterations per mapping frame", lo=1, hi=100_000)
    first_iters: int = knob(
        60, "mapping iterations of the first frame (the map from nothing)", lo=1, hi=100_000)
    n_pixels: int = knob(512, "rays per mapping iteration", lo=1, hi=10_000_000)
    window: int = knob(
        5, "active keyframes per mapping call (Sec. IV-A: 5 in rooms, 10 in large scenes)",
        lo=1, hi=1000)
    keyframe_every: int = knob(5, "a keyframe every k frames", lo=1, hi=10_000)
    global_keyframes: int = knob(
        0, "keyframes added to each window from the whole run (NICE-SLAM's global selection)",
        lo=0, hi=10_000)
    current_ratio: float = knob(
        0.0, "share of each batch's rays from the current frame; 0 = uniform over the window",
        lo=0, hi=1)
    mid_ratio: float = knob(
        0.4, "share of each mapping call on the mid grid alone (Sec. III-E stages)", lo=0, hi=1)
    fine_ratio: float = knob(
        0.6, "end of the mid + fine stage, as a share of the call", lo="mid_ratio", hi=1)
    lr_mid: float = knob(0.05, "Adam lr of the mid grid, mid stage", lo=0, hi=10)
    lr_mid_joint: float = knob(0.05, "Adam lr of the mid grid in the later stages", lo=0, hi=10)
    lr_fine: float = knob(0.05, "Adam lr of the fine grid", lo=0, hi=10)
    lr_coarse: float = knob(0.05, "Adam lr of the coarse grid", lo=0, hi=10)
    lr_detail: float = knob(
        0.002, "Adam lr of the geometry detail hash (field.detail_levels > 0)", lo=0, hi=10)
    lr_color: float = knob(0.05, "Adam lr of the colour grid / hash table", lo=0, hi=10)
    lr_decoder: float = knob(0.005, "Adam lr of the colour decoder", lo=0, hi=10)
    lr_beta: float = knob(
        0.0, "Adam lr of VolSDF's beta; 0 = keep field.beta_init (a learned beta grows)", lo=0,
        hi=10)
    pose_lr: float = knob(
        0.0, "bundle adjustment: Adam lr of the window's keyframe poses; 0 = off", lo=0, hi=1)
    color_weight: float = knob(0.3, "lambda_c: colour loss weight", lo=0, hi=100)
    eikonal_weight: float = knob(0.1, "lambda_e: Eikonal loss weight", lo=0, hi=100)
    eikonal_points: int = knob(
        1024, "points per iteration of the Eikonal loss", lo=0, hi=10_000_000)
    sdf_weight: float = knob(
        10.0, "direct SDF supervision from depth (mapper.sdf_supervision); 0 = the paper's losses "
        "only", lo=0, hi=1e6)
    sdf_band: float = knob(
        0.1, "truncation band of that supervision", unit="m", lo=0, hi=10, lo_open=True)
    sdf_rays: int = knob(
        512, "rays per iteration whose samples get the SDF supervision", lo=0, hi=10_000_000)
    sdf_samples: int = knob(
        16, "extra uniform samples per such ray in [near, D + band]", lo=0, hi=10_000)
    surface_color_points: int = knob(
        0, "points per colour-stage iteration on the observed surface (a window pixel's depth), "
        "whose colour L1 trains the colour grid and decoder alone", lo=0, hi=10_000_000)
    surface_color_weight: float = knob(
        0.3, "weight of that colour L1", lo=0, hi=100)
    surface_color_decoder: bool = knob(
        True, "that L1 trains the colour decoder too (else the colour grid alone)")
    hole_rays: int = knob(
        0, "rays per colour-stage iteration from pixels without depth: their colour, placed near "
        "the nearest measured depth",
        lo=0, hi=10_000_000)
    hole_std: float = knob(
        0.1, "those rays sample N(nearest pixel's depth, this^2) and take it as their S",
        unit="m", lo=0, hi=10, lo_open=True)
    hole_strat: int = knob(8, "stratified samples per such ray", lo=0, hi=1024)
    hole_surface: int = knob(8, "samples per such ray around its filled depth", lo=1, hi=1024)
    hole_depth_weight: float = knob(
        0.1, "weight of those rays' depth NLL against the nearest pixel's depth", lo=0, hi=100)
    min_render_std: float = knob(
        0.05, "floor on the rendered S inside the depth NLL", unit="m", lo=0, hi=10)
    nll_mask: str = knob(
        "floored", "depth NLL mask (|D_hat - D| > S or S_hat > S): on the floored S_hat "
        "(floored), on S_hat itself (paper), or none (off)",
        choices=("floored", "paper", "off"))
    bounds_margin: float = knob(
        0.5, "free space kept around observed points in the map bounds", unit="m", lo=0, hi=100)
    min_valid_ratio: float = knob(
        0.02, "frames with a smaller share of valid depth are not mapped (their turn passes on)",
        lo=0, hi=1)
    first_threads: int = knob(
        2, "threads that each take a share of a batch of the first frame's mapping call, which "
        "runs before tracking starts (as final_threads)", lo=1, hi=256)
    final_iters: float = knob(
        2.5, "colour-stage iterations per keyframe over all keyframes after the last frame, before "
        "the mesh and the map figures (a fixed cost per frame); 0 = none", lo=0, hi=10_000)
    final_pixels: int = knob(
        1024, "rays per such iteration; 0 = n_pixels", lo=0, hi=10_000_000)
    final_hole_rays: int = knob(
        256, "rays per such iteration from pixels without depth (as mapping.hole_rays, with the "
        "hole_* settings); 0 = none", lo=0, hi=10_000_000)
    final_threads: int = knob(
        2, "threads that each take a share of such a batch (tracking is done by then)",
        lo=1, hi=256)
    final_geometry_lr: float = knob(
        0.1, "the geometry grids' lr in those iterations, as a share of the colour stage's",
        lo=0, hi=10)


@dataclass
class MeshConfig:
    voxel: float = knob(0.03, "marching-cubes step", unit="m", lo=1e-3, hi=10)
    cull: bool = knob(True, "remove mesh parts no keyframe saw")
    cull_frames: str = knob(
        "keyframes", "frames whose depth decides what was seen: every tracked frame or keyframes",
        choices=("all", "keyframes"))
    depth_tol: float = knob(
        0.1, "depth behind the observed surface still counted as seen", unit="m", lo=0, hi=10)
    free_space_tol: float = knob(
        0.05, "vertices this far in front of a keyframe's depth are floaters, removed; 0 = kept",
        unit="m", lo=0, hi=10)
    min_component: int = knob(
        100, "connected pieces of fewer faces are removed after culling", lo=0, hi=100_000_000)
    chunk: int = knob(65536, "SDF queries per batch of the extraction", lo=1, hi=100_000_000)


@dataclass
class OutputConfig:
    eval_views: int = knob(
        50, "poses spread over the run where the map alone is rendered for Depth L1 / PSNR",
        lo=0, hi=100_000)
    eval_step: int = knob(8, "those renders use every k-th pixel", lo=1, hi=64)
    eval_strat: int = knob(16, "stratified samples per pass of those renders", lo=0, hi=1024)
    eval_surface: int = knob(16, "surface samples per pass of those renders", lo=0, hi=1024)
    eval_passes: int = knob(
        2, "coarse-to-fine passes of those renders (no depth prior)", lo=1, hi=10)
    floater_tol: float = knob(
        0.05, "mesh in front of an observed depth by more than this counts as floater",
        unit="m", lo=0, hi=10, lo_open=True)
    n_renders: int = knob(
        3, "frames rendered into renders/ (and keyframes into priors/)", lo=0, hi=10_000)
    render_step: int = knob(2, "renders/ use every k-th pixel", lo=1, hi=64)
    mesh_views: int = knob(4, "PNG pictures of the mesh in mesh_views/", lo=0, hi=100)
    render_strat: int = knob(8, "stratified samples of the *_guided renders", lo=0, hi=1024)
    render_surface: int = knob(16, "surface samples of the *_guided renders", lo=1, hi=1024)
    render_chunk: int = knob(4096, "rays per batch of every render", lo=1, hi=10_000_000)
    mesh: bool = knob(True, "extract mesh.ply at the end")
    report: bool = knob(True, "write report.html at the end")
    checkpoint_every: int = knob(
        0, "checkpoint.pt every N frames; 0 = by time only", lo=0, hi=10_000_000)
    checkpoint_s: float = knob(
        300.0, "checkpoint.pt after this much work since the last one", unit="s", lo=0, hi=1e7)
    threads: int = knob(
        0, "Python threads rendering the finish's views; 0 = one per core", lo=0, hi=256)


@dataclass
class SLAMConfig:
    dataset: str = knob(
        "auto", "dataset kind: picks the per-kind presets; auto = from the data",
        choices=DATASET_KINDS)
    seed: int = knob(
        0, "seed of every random choice: the same seed gives the same run", lo=0, hi=2**63 - 1)
    device: str = knob("cpu", "cpu or cuda[:N]")
    mode: str = knob(
        "parallel", "parallel: tracking and mapping threads on a fixed schedule; sequential: one "
        "thread", choices=("sequential", "parallel"))
    mapping_only: bool = knob(False, "map with ground-truth poses, no tracking")
    resolution: str = knob(
        "", "WIDTHxHEIGHT `neslam run` resizes a folder's frames to when --resolution is not "
        "given ('' = their own size); datasets opened in code and bench rows keep theirs")
    threads: int = knob(1, "torch intra-op threads; 0 = torch's default", lo=0, hi=256)
    field: FieldConfig = dc_field(default_factory=FieldConfig)
    decoder_weights: str = knob("", "pretrained geometry decoders; empty = the shipped file")
    render: RenderConfig = dc_field(default_factory=RenderConfig)
    prior: PriorConfig = dc_field(default_factory=PriorConfig)
    tracking: TrackingConfig = dc_field(default_factory=TrackingConfig)
    refine: RefineConfig = dc_field(default_factory=RefineConfig)
    mapping: MappingConfig = dc_field(default_factory=MappingConfig)
    mesh: MeshConfig = dc_field(default_factory=MeshConfig)
    output: OutputConfig = dc_field(default_factory=OutputConfig)

    # --- (de)serialisation --------------------------------------------------------------------
    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_yaml_preset(cls, name: str, overrides: list[str] | None = None) -> SLAMConfig:
        """The shipped preset ``neslam/configs/slam/<name>.yaml``."""
        from neslam.resources import config_path

        return load_config(config_path("slam", f"{name}.yaml"), overrides)

    @classmethod
    def from_dict(cls, d: dict) -> SLAMConfig:
        cfg = _build(cls, d, "")
        cfg.validate()
        return cfg

    @classmethod
    def from_saved(cls, d: dict) -> SLAMConfig:
        """The config of a run folder or checkpoint. Runs written before the per-dataset
        values moved into the presets say 0 for ``tracking.lr`` and ``mapping.window``,
        meaning their dataset kind's value: that is the kind's preset's value now."""
        d = copy.deepcopy(d)
        legacy = [(sec, key) for sec, key in (("tracking", "lr"), ("mapping", "window"))
                  if isinstance(d.get(sec), dict) and d[sec].get(key) == 0]
        if legacy:
            from neslam.resources import config_path

            kind = d.get("dataset") or "auto"
            preset = load_config(config_path("slam", f"{'synthetic' if kind == 'auto' else kind}"
                                                      f".yaml"))
            for sec, key in legacy:
                d[sec][key] = getattr(getattr(preset, sec), key)
        return cls.from_dict(d)

    def validate(self) -> None:
        """Every knob against its range or choices (:func:`knob`), then the rules that tie
        knobs together; the first fault is a :class:`ConfigError` naming its field."""
        if not isinstance(self.field, FieldConfig):
            raise ConfigError("field", f"must be a FieldConfig, got {type(self.field).__name__}")
        check_knobs(self)
        for f in dataclasses.fields(self):
            sec = getattr(self, f.name)
            if hasattr(sec, "validate"):  # a section with rules of its own (FieldConfig)
                sec.validate(f"{f.name}.")
            elif dataclasses.is_dataclass(sec):
                check_knobs(sec, f"{f.name}.")
        if self.resolution:
            size(self.resolution)
        if not (self.device == "cpu" or self.device.startswith("cuda")):
            raise ConfigError("device", f"must be 'cpu' or 'cuda[:N]', got '{self.device}'")
        for name, sec in (("render", self.render), ("tracking", self.tracking)):
            if sec.n_strat + sec.n_surface < 2:
                raise ConfigError(f"{name}.n_strat", "n_strat + n_surface must be >= 2")
        o = self.output
        if o.eval_strat + o.eval_surface < 2:
            raise ConfigError("output.eval_strat", "eval_strat + eval_surface must be >= 2")
        if self.prior.online and self.prior.kind != "learned":
            raise ConfigError("prior.online", "needs prior.kind=learned (a network to update)")
        if self.field.seed != 0:
            raise ConfigError("field.seed", "a run's field takes the run's seed: set seed instead")
        if self.tracking.patch_size % 2 == 0:
            raise ConfigError("tracking.patch_size",
                              f"must be odd, got {self.tracking.patch_size}")


def iter_knobs(cfg: SLAMConfig):
    """``(dotted name, value, knob metadata, section object)`` of every knob of ``cfg``."""
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            for g in dataclasses.fields(value):
                yield f"{f.name}.{g.name}", getattr(value, g.name), g.metadata, value
        elif "help" in f.metadata:
            yield f.name, value, f.metadata, cfg


# --- loading -----------------------------------------------------------------------------------
def size(text: str | None, field: str = "resolution") -> tuple[int, int] | None:
    """``"320x240"`` -> ``(320, 240)``; ``""`` / None -> None; else a :class:`ConfigError`."""
    if not text:
        return None
    try:
        w, h = (int(v) for v in str(text).lower().split("x"))
    except ValueError:
        raise ConfigError(field, f"expected WIDTHxHEIGHT, got '{text}'") from None
    if w <= 0 or h <= 0:
        raise ConfigError(field, f"must be positive, got '{text}'")
    return w, h


SYSTEMS = ("neslam", "nice-slam")  # neslam/configs/systems/<name>.yaml


def system_path(name: str) -> Path:
    """The shipped system preset ``neslam/configs/systems/<name>.yaml``: which parts run
    (tracker, depth prior), laid over a dataset kind's preset."""
    if name not in SYSTEMS:
        raise ConfigError("system", f"must be one of {list(SYSTEMS)}, got {name!r}")
    from neslam.resources import config_path

    return config_path("systems", f"{name}.yaml")


def load_config(path: str | Path | None = None, overrides: list[str] | None = None,
                system: str | None = None) -> SLAMConfig:
    """Defaults, then the YAML file ``path`` (which may ``inherit:`` another), then the system
    preset ``system`` (:data:`SYSTEMS`), then overrides."""
    data: dict = {}
    if path is not None:
        data = read_yaml(path)
    if system:
        data = merge(data, read_yaml(system_path(system)))
    for item in overrides or []:
        key, value = parse_override(item)
        _set_path(data, key, value)
    return SLAMConfig.from_dict(data)


def read_yaml(path: str | Path, _seen: tuple = ()) -> dict:
    """Read a config YAML; ``inherit: other.yaml`` (relative to the file) is merged under it."""
    path = Path(path)
    if path.resolve() in _seen:
        raise ConfigError("inherit", f"{path}: inheritance cycle")
    if not path.is_file():
        raise ConfigError("config", f"file not found: {path}")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise ConfigError("config", f"{path}: invalid YAML: {e}") from None
    if not isinstance(data, dict):
        raise ConfigError("config", f"{path}: top level must be a mapping")
    parent = data.pop("inherit", None)
    if parent is None:
        return data
    base = read_yaml(path.parent / parent, _seen + (path.resolve(),))
    return merge(base, data)


def merge(base: dict, top: dict) -> dict:
    """Recursive dict merge; ``top`` wins."""
    out = dict(base)
    for k, v in top.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def parse_override(item: str) -> tuple[str, object]:
    """``"mapping.iters=40"`` -> ``("mapping.iters", 40)`` (value parsed as YAML)."""
    if "=" not in item:
        raise ConfigError(item, "override must look like key.sub=value")
    key, raw = item.split("=", 1)
    key = key.strip()
    if not key:
        raise ConfigError(item, "override has an empty key")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return key, value


def config_to_yaml(cfg: SLAMConfig) -> str:
    return yaml.safe_dump(cfg.to_dict(), sort_keys=False)


def save_config(cfg: SLAMConfig, path: str | Path) -> None:
    from neslam.io_utils import atomic_write_text

    atomic_write_text(path, config_to_yaml(cfg))


# --- helpers -------------------------------------------------------------------------------------
def _set_path(data: dict, key: str, value) -> None:
    parts = key.split(".")
    node = data
    for p in parts[:-1]:
        nxt = node.get(p)
        if not isinstance(nxt, dict):
            nxt = {}
            node[p] = nxt
        node = nxt
    node[parts[-1]] = value


def _build(cls, d, prefix: str):
    if not isinstance(d, dict):
        raise ConfigError(prefix.rstrip(".") or "config", f"expected a mapping, got {d!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in d.items():
        name = f"{prefix}{key}"
        if key not in names:
            raise ConfigError(name, f"unknown field (known: {', '.join(sorted(names))})")
        tp = hints[key]
        if dataclasses.is_dataclass(tp):
            kwargs[key] = _build(tp, value, name + ".")
        else:
            kwargs[key] = _coerce(name, tp, value)
    try:
        return cls(**kwargs)
    except ConfigError as e:  # a section that checks itself on construction (FieldConfig)
        if prefix and not e.field.startswith(prefix):
            raise ConfigError(prefix + e.field, e.message) from None
        raise


def _coerce(name: str, tp, value):
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _coerce(name, args[0], value)
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(name, f"expected true/false, got {value!r}")
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value):
            raise ConfigError(name, f"expected an integer, got {value!r}")
        return int(value)
    if tp is float:
        if isinstance(value, str):
            # YAML 1.1 reads "1e-3" (no dot) as a string; a user typing it means the number
            try:
                value = float(value)
            except ValueError:
                raise ConfigError(name, f"expected a number, got {value!r}") from None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(name, f"expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(name, f"must be finite, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(name, f"expected a string, got {value!r}")
        return value
    if tp is dict or origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(name, f"expected a mapping, got {value!r}")
        return dict(value)
    return value
