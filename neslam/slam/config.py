"""SLAM configuration: dataclass defaults, YAML on top, ``--set a.b=c`` overrides on top of that.

Every value is checked once, in :meth:`SLAMConfig.validate`, so that a typo or an out-of-range
number fails before a run starts, with a :class:`~neslam.errors.ConfigError` naming the field
(``mapping.iters``, not "bad value").
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass
from dataclasses import field as dc_field
from pathlib import Path

import yaml

from neslam.errors import ConfigError

# Sec. IV-A tracking learning rates. They were tuned for the paper's (quaternion, translation)
# parameterisation; ours is a right se(3) increment on PoseParameter, where a unit step moves
# the camera ~1 m / 1 rad, so the values below are our own, measured on the synthetic room and
# tum_fr1_rpy_200 (see benchmarks/slam_benchmark.py); the paper's value is given alongside.
TRACKING_LR = {
    "replica": 1e-3,  # paper 1e-3
    "scannet": 5e-4,  # paper 5e-4
    "tum": 2e-3,  # paper 1e-2: far too large for a unit-scale se(3) step
    "synthetic": 1e-3,  # measured: 2.7 cm / 1.2 deg -> 0.8 cm / 0.3 deg; 3e-3 overshoots
}
# Room-size scenes use 5 active mapping frames, large real scenes 10 (Sec. IV-A).
WINDOW = {"replica": 5, "synthetic": 5, "tum": 10, "scannet": 10}

DATASET_KINDS = ("auto", "tum", "replica", "scannet", "synthetic")


@dataclass
class RenderConfig:
    near: float = 0.1  # metres along camera z
    far: float = 6.0
    n_strat: int = 32
    n_surface: int = 16
    # Surface samples are drawn from N(D, max(S, this)^2): the sensor S (~5 mm at 2 m) is far
    # narrower than the surface error of a young map, which would then fall between samples.
    surface_std_min: float = 0.03


@dataclass
class PriorConfig:
    """Depth prior (D, S) given to the sampler and the depth losses."""

    # "sensor": raw depth, S from the Kinect noise model; "constant": S = constant;
    # "learned": D and S from the shipped depth completion network (neslam.nets)
    kind: str = "sensor"
    # S = scale * (a + b * (z - z0)^2): the axial noise of a structured-light sensor
    # (Nguyen et al. 2012), in metres.
    sensor_a: float = 0.0012
    sensor_b: float = 0.0019
    sensor_z0: float = 0.4
    scale: float = 1.0
    floor: float = 0.01  # lower bound on S: keeps the NLL loss and sampling well conditioned
    constant: float = 0.02
    # learned prior only: after each mapping call on a keyframe, one Adam step of the network
    # on that frame, with the Gaussian NLL against the depth the map renders there (the
    # paper's online incremental update); online_rays pixels are rendered for the target
    online: bool = False
    online_lr: float = 1e-5
    online_rays: int = 1024


@dataclass
class TrackingConfig:
    iters: int = 8
    n_pixels: int = 384
    # Tracking rays always have a depth prior near the surface, so fewer stratified samples
    # than mapping suffice (CPU budget); the surface samples do the work.
    n_strat: int = 8
    n_surface: int = 16
    lr: float = 0.0  # 0 = the per-dataset value of TRACKING_LR
    color_weight: float = 0.15  # lambda_1, Sec. IV-A
    edge: int = 8  # pixels ignored at the border (undistortion / depth-edge artefacts)
    # failure detection: the optimised pose is rejected (motion model used instead) when
    # the loss is non-finite, ends above `max_loss_ratio` x its start, or the pose jumps more
    # than these from the guess it started from (constant velocity, odometry or keypoints);
    # an odometry guess itself must lie within them of the constant-velocity guess.
    max_loss_ratio: float = 3.0
    max_translation: float = 0.15  # metres
    max_rotation_deg: float = 15.0
    min_valid_pixels: int = 30  # fewer valid depth pixels: colour-only tracking
    # lr of the last iteration as a fraction of the first (geometric decay): a large first
    # step reaches the fast rotations of hand-held sequences, the small last ones settle
    lr_decay: float = 1.0
    # translation step per rotation step: Adam moves every se(3) coordinate by ~lr per
    # iteration, i.e. 1 cm per 0.57 deg at lr 1e-2, far more translation than a hand-held
    # camera makes in 1/30 s
    lr_trans_ratio: float = 1.0
    # the pose kept is the mean (in the tangent space of the start pose) of the last
    # average_iters iterates; 0 = the last iterate
    average_iters: int = 0
    # how frames tracked with keypoints optimise their pose: "adam" (NICE-SLAM: `iters`
    # steps at `lr`) or "gauss_newton" (`gn_iters` IRLS Gauss-Newton steps on the same loss,
    # Levenberg-Marquardt damping `gn_damping`, each step clipped to gn_max_step_m /
    # gn_max_step_deg; neslam.slam.gauss_newton). Random pixels always use Adam: redrawn
    # every step, they give each GN step a different sample to fit exactly (on GT maps,
    # damping 0.1: 1.47 cm from the GT start against Adam's 0.31). Three GN steps cost
    # about as much as eight Adam steps. Measured before the Huber fix of
    # NormalEquations.add_l1 (plain L1 gradients, which chatter near the minimum): on maps
    # built with GT poses (benchmarks/tracking_on_maps.py, tum_fr1_rpy_200, 26 frames)
    # keypoint tracking from the GT pose ended 0.17 / 0.29 cm from it at damping 3 / 1 (Adam:
    # 0.48), from the odometry prior (0.32 cm) at 0.34 / 0.38 cm (Adam: 0.54); full runs
    # (keypoints, seed 0) had a smaller frame-to-frame error (0.25 / 0.33 / 0.22 cm RMS per
    # camera axis, Adam 0.28 / 0.32 / 0.35) but a constant drift (-0.04 / +0.04 cm per frame
    # in camera x / y) and a worse ATE: 3.63 / 3.44 cm (Adam 2.65); the synthetic room gained
    # (0.99 -> 0.80 / 0.96 cm). With the fix, the synthetic room (seeds 0 / 1) scores 0.74 /
    # 0.75 cm (Adam 0.99 / 1.18), so its preset uses it; TUM stays on Adam: with the fix
    # 3.60 cm (Adam 2.65), and on the colour-free TUM preset 3.57 (Adam 2.35), seed 0.
    keypoint_solver: str = "adam"
    gn_iters: int = 3
    gn_damping: float = 3.0
    gn_max_step_m: float = 0.02
    gn_max_step_deg: float = 1.0
    # where each frame's optimisation starts: "velocity" (constant-velocity model) or
    # "odometry" (OpenCV dense RGB-D odometry from the previous frame, checked against the
    # velocity guess with the jump limits above; neslam.slam.motion_prior)
    motion_prior: str = "velocity"
    # share of the valid pixels the odometry prior uses (OpenCV's default 0.07). Frame to
    # frame at 320x240, 1.0 cuts the translation error on synthetic rooms: seed-0 room
    # 0.34 -> 0.07 cm (0.07 overestimated the translation by 26 %), rotation 0.058 -> 0.024
    # deg; three other rooms 0.30 -> 0.20, 0.19 -> 0.07, 0.21 -> 0.08 cm. tum_fr1_rpy_200:
    # about the same (0.36 -> 0.34 cm, 0.33 -> 0.37 deg), so the TUM preset keeps 0.07
    odometry_points: float = 1.0
    # --- keypoint tracking (Sec. III-D/E) ---------------------------------------------------
    # "random": n_pixels uniform valid-depth pixels redrawn every iteration, L_D_v + l1 L_c
    # (NICE-SLAM's tracker, the core's baseline); "keypoints": the frame's detected keypoints
    # with patch-wise losses and the ICP term; too few keypoints fall back to random pixels.
    selector: str = "random"
    # keypoint mode tracks at this multiple of the lr (frames that fall back to random pixels
    # keep the lr). The TUM preset doubles it; on the synthetic room, where the lr is already
    # 4x TUM's, doubling it made keypoint ATE worse: 0.99 / 1.18 -> 1.31 / 1.98 cm (seeds 0 / 1)
    keypoint_lr_scale: float = 1.0
    # tracking keypoints (x 9 rays with 3x3 patches): 32 = 288 rays, three quarters of the
    # random tracker's 384, to pay for detection and refinement. 60 frames alone, s/frame
    # against random pixels: tum_fr1_rpy_200 2.06 / 2.12, synthetic room 2.02 / 1.86
    n_keypoints: int = 32
    min_keypoints: int = 12  # fewer detected: random pixels fill up (logged)
    keypoint_threshold: float = 0.005
    keypoint_nms: int = 3
    patch_loss: bool = True  # 3x3 patch per keypoint; False = its centre pixel only
    # tracking keypoints whose patch spans a depth step above this (metres) are skipped; 0 = off
    keypoint_max_depth_step: float = 0.0
    # best keypoint of each cell of a grid x grid split of the image first; 0 = by score only
    keypoint_grid: int = 0
    patch_size: int = 3
    depth_weight: float = 0.35  # lambda_pD of the plain patch depth L1 (keypoint mode)
    icp_weight: float = 0.2  # lambda_2 of L_ICP; 0 = off (the "w/o ICP loss" ablation)
    icp_keypoints: int = 150  # detections per frame the ICP correspondences come from
    # correspondence of a projected previous keypoint: the current keypoint of best
    # descriptor similarity within icp_radius px (0 = simply the nearest one); pairs
    # farther apart than icp_max_px are outliers
    icp_radius: float = 8.0
    icp_max_px: float = 24.0
    icp_trim: float = 0.5  # fraction of ICP pairs kept (smallest errors); 1 = all
    # keyframes (besides the previous frame) whose keypoints also enter L_ICP, one term each:
    # those that see most of the current view. 0 = the previous frame only (the paper's term)
    # The odometry guess lands within a few pixels, so pairs are searched within 8 px (at GT
    # poses on tum_fr1_rpy_200, previous-frame pairs within 3 px of the true projection: 40 %
    # at 24 px, 64 % at 8 px; keyframe pairs 19 -> 45 %). tum_fr1_rpy_200, seeds 0 / 1 / 2:
    # ATE 2.71 / 2.96 / 2.89 cm with 3 references against 3.48 / 3.61 (s0 / s1) for the
    # previous frame alone at 24 px; synthetic room, seed 0: 0.99 cm against 3.09
    icp_keyframes: int = 3
    # keypoint mode: start from the ICP term's closed-form minimiser (RANSAC rigid fit of the
    # matched keypoints' 3-D points) instead of the constant-velocity guess when at least
    # init_min_inliers pairs agree within init_threshold metres. Not where the odometry motion
    # prior succeeded: its guess is the better start
    init_from_keypoints: bool = True
    # "rigid": 3-D -> 3-D RANSAC + Umeyama; "pnp": 3-D -> 2-D (OpenCV RANSAC PnP). Measured
    # from GT previous poses on tum_fr1_rpy_200 (40 pairs): rigid 0.61 cm / 0.45 deg mean
    # error, pnp 1.53 cm / 0.81 deg (outliers up to 6.9 deg)
    init_method: str = "rigid"
    init_min_inliers: int = 15
    init_threshold: float = 0.02  # metres (rigid)
    init_px: float = 3.0  # reprojection inlier threshold (pnp)
    # descriptor check of each ICP pair: cosine of the two descriptors must reach this
    # (-1 = no check)
    icp_min_similarity: float = 0.3


@dataclass
class RefineConfig:
    """NeRF-based self-supervised refinement of the keypoint net (Sec. III-D), keypoint mode."""

    enabled: bool = True
    # refine on every k-th keyframe. tum_fr1_rpy_200, seed 0, 48 keypoints: ATE 2.82 cm without
    # refinement, 2.71 on every 3rd, 3.10 on every 6th: within the seed-to-seed spread, so the
    # cheaper one. TUM preset (colour-free), seeds 0-3: every 6th 2.35 / 2.36 / 2.62 / 3.22 cm
    # (RPE-30 rotation 2.23 deg mean), every 3rd 2.45 / 2.59 / 2.70 / 2.70 (2.14 deg; +0.1 s per
    # frame), every 2nd 2.55 / - / - / 2.65 (seeds 0 / 3): the same mean ATE, so still the 6th.
    # Off (refine.enabled false), seeds 0-3: 2.48 / 2.94 / 2.73 / 2.97 cm (2.78; RPE-30 2.11)
    every: int = 6
    views: int = 1  # virtual views rendered per refinement
    steps: int = 3  # detector updates per refinement
    lr: float = 3e-4
    rot_deg: float = 5.0  # perturbation of the virtual views
    trans_m: float = 0.05
    # virtual views are rendered at this fraction of the frame size and upsampled: a full
    # 320x240 render costs seconds on a CPU
    scale: float = 0.5
    # render passes of a virtual view (render_image's prior_passes: the views have no depth
    # prior). 3 -> 2 on a tum_fr1_rpy_200 map: 28 % less time, median depth change 0.03 cm
    render_passes: int = 2
    # the keyframe's depth, forward-warped into each virtual view, as its render prior: one
    # pass for the pixels it covers instead of render_passes. On a tum_fr1_rpy_200 map (GT
    # poses, 8 keyframes): 35 % less render time, 96.7 % of the keypoint labels equal to
    # those of a 3-pass render (2 passes: 98.3 %)
    warped_prior: bool = True
    train: str = "detector"  # "detector": head only; "all": encoder too (drifts descriptors)


@dataclass
class MappingConfig:
    every: int = 5  # map every k frames
    iters: int = 15
    first_iters: int = 60  # the first frame builds the map from nothing
    n_pixels: int = 512
    window: int = 0  # active keyframes; 0 = per-dataset value of WINDOW
    keyframe_every: int = 5
    # keyframes added to each window from the whole run, overlapping the current view or not
    # (NICE-SLAM's global keyframe selection; keyframes.select_window)
    global_keyframes: int = 0
    # fraction of each batch's rays taken from the current frame (0 = uniform over the window).
    # 0: measured, 0.5 made tum_fr1_rpy_200 mapping-only (40 frames) worse, 16.3 -> 19.2 cm
    current_ratio: float = 0.0
    # stage split of each mapping call: mid only, then mid + fine, then everything (Sec. III-E).
    # 0.2 / 0.3 helped mapping at GT poses (synthetic room, seed 0: Comp-ratio 79.8 -> 84.2 %,
    # rendered Depth L1 2.57 -> 2.45 cm) but not full SLAM (Depth L1 2.7 -> 3.9 / 9.4, seeds 0 / 1)
    mid_ratio: float = 0.4
    fine_ratio: float = 0.6
    # NICE-SLAM's stage rates (0.1 / 0.005 / 0.001) left fresh grids of our decoders stuck;
    # 0.05 for every grid was the best of the few settings measured on an 80x60 room.
    lr_mid: float = 0.05
    lr_mid_joint: float = 0.05
    lr_fine: float = 0.05
    lr_coarse: float = 0.05
    lr_color: float = 0.05
    lr_decoder: float = 0.005
    # VolSDF's learnable beta, at its own rate. Adam moves it by about this much per colour-stage
    # step, i.e. by its whole initial value (0.005): on tum_fr1_rpy_200 it walks to 0.03-0.04
    # within the first mapping call, and the render then sits 1.5 cm behind the observed depth
    # (median, 0-2 m), which pulls every tracked pose forward along the view rays. 0 keeps
    # field.beta_init (the TUM preset); the synthetic room tracks better with the learned one.
    lr_beta: float = 0.005
    # bundle adjustment: Adam lr on the window's keyframe poses (right se(3) increments, as
    # tracking's, Adam moments kept per keyframe across calls) in the colour stage; frame 0
    # stays fixed, mapping-only runs keep their GT poses. 0 = off, in every preset. At 5e-4,
    # seed 0: tum_fr1_rpy_200 random pixels 3.64 -> 3.09 cm (RPE-30 rotation 3.10 -> 2.67
    # deg), keypoints 2.65 -> 2.64 cm but 2.22 -> 2.47 deg (1e-3: 2.64 / 2.34); synthetic room
    # keypoints 0.99 -> 1.19 cm. Mapping iterations ~10-25 % slower. A fresh Adam per call (its
    # first steps are lr x sign whatever the noise) scored 3.02 / 2.77 cm (random / keypoints)
    # on TUM, 2.01 / 1.08 on the synthetic room
    pose_lr: float = 0.0
    color_weight: float = 0.3  # lambda_c
    eikonal_weight: float = 0.1  # lambda_e
    eikonal_points: int = 1024
    # direct SDF supervision from depth (see mapper.sdf_supervision); 0 = paper losses only
    sdf_weight: float = 10.0
    sdf_band: float = 0.1
    # rays per iteration whose samples get the SDF supervision; 512 = every rendered ray. On
    # tum_fr1_rpy_200 (20 frames, GT poses) 256 -> 512 took the map's depth L1 from 5.1 / 3.9 to
    # 2.9 / 3.2 cm (seeds 0 / 1); 1024 rays at the same weight scored 4.1
    sdf_rays: int = 512
    sdf_samples: int = 16  # extra uniform samples per such ray in [near, D + band]
    min_render_std: float = 0.05  # floor on the rendered S_hat inside the depth NLL (metres)
    bounds_margin: float = 0.5  # metres of free space kept around observed points
    min_valid_ratio: float = 0.02  # frames with less valid depth are not mapped


@dataclass
class MeshConfig:
    # marching-cubes step (metres). 0.05 -> 0.03 on the synthetic room (mapping only, 100
    # frames): Comp 3.69 -> 3.43 cm, Comp-ratio 78.2 -> 81.5 %, extraction 1.4 -> 5.4 s
    voxel: float = 0.03
    cull: bool = True
    depth_tol: float = 0.1  # metres behind the observed surface still counted as seen
    # vertices this far (metres) in front of a keyframe's depth lie in space the camera saw
    # through: floaters, removed (0 = kept)
    free_space_tol: float = 0.05
    min_component: int = 100  # connected pieces of fewer faces are removed after culling
    chunk: int = 65536


@dataclass
class OutputConfig:
    # the honest map metrics (neslam.slam.map_eval): the field rendered without any depth
    # prior at eval_views poses spread over the run, on every eval_step-th pixel, with
    # eval_passes coarse-to-fine passes of eval_strat + eval_surface samples per ray
    eval_views: int = 50
    eval_step: int = 8
    eval_strat: int = 16
    eval_surface: int = 16
    eval_passes: int = 2
    floater_tol: float = 0.05  # metres in front of an observed depth that count as floater
    # frames rendered into renders/ on every render_step-th pixel, unguided (eval_passes
    # passes of render_strat + render_surface samples per ray)
    n_renders: int = 3
    render_step: int = 2
    mesh_views: int = 4  # PNG pictures of the mesh in mesh_views/
    # the *_guided figures: the n_renders frames on every eval_step-th pixel, their samples
    # following the frame's own depth prior (render_strat stratified + render_surface)
    render_strat: int = 8
    render_surface: int = 16
    render_chunk: int = 4096
    mesh: bool = True
    report: bool = True  # report.html (neslam.slam.report) at the end of the run
    # checkpoint.pt (for --resume, `neslam render` / `neslam mesh`): after every
    # checkpoint_every frames (0 = by time only), after checkpoint_s seconds of work since the
    # last one, and at the end
    checkpoint_every: int = 0
    checkpoint_s: float = 300.0
    # Python threads rendering the finish's views side by side (0 = one per core); each
    # torch op keeps the run's `threads` intra-op threads
    threads: int = 0


@dataclass
class SLAMConfig:
    dataset: str = "auto"  # selects the tracking lr and window presets
    seed: int = 0
    device: str = "cpu"
    mode: str = "parallel"  # tracking and mapping threads; "sequential": one thread
    mapping_only: bool = False  # use ground-truth poses, map only
    # torch intra-op threads, 0 = torch default. 1 by default: on a busy 2-core machine two
    # OpenMP threads per op ran 10-30x slower than one (measured), and the parallel mode
    # already keeps both cores busy with its two threads.
    threads: int = 1
    field: dict = dc_field(default_factory=dict)  # overrides of neslam.field.FieldConfig
    decoder_weights: str = ""  # pretrained geometry decoders; "" = the shipped file
    render: RenderConfig = dc_field(default_factory=RenderConfig)
    prior: PriorConfig = dc_field(default_factory=PriorConfig)
    tracking: TrackingConfig = dc_field(default_factory=TrackingConfig)
    refine: RefineConfig = dc_field(default_factory=RefineConfig)
    mapping: MappingConfig = dc_field(default_factory=MappingConfig)
    mesh: MeshConfig = dc_field(default_factory=MeshConfig)
    output: OutputConfig = dc_field(default_factory=OutputConfig)

    # --- presets --------------------------------------------------------------------------
    def kind(self) -> str:
        return "synthetic" if self.dataset == "auto" else self.dataset

    def tracking_lr(self) -> float:
        return self.tracking.lr if self.tracking.lr > 0 else TRACKING_LR[self.kind()]

    def window(self) -> int:
        return self.mapping.window if self.mapping.window > 0 else WINDOW[self.kind()]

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

    def validate(self) -> None:
        _check_choice("dataset", self.dataset, DATASET_KINDS)
        _check_choice("mode", self.mode, ("sequential", "parallel"))
        if not (self.device == "cpu" or self.device.startswith("cuda")):
            raise ConfigError("device", f"must be 'cpu' or 'cuda[:N]', got '{self.device}'")
        _check_range("threads", self.threads, 0, 256)
        _check_range("seed", self.seed, 0, 2**63 - 1)
        r = self.render
        _check_range("render.near", r.near, 1e-4, 100, lo_open=False)
        _check_range("render.far", r.far, r.near, 1000, lo_open=True)
        _check_range("render.n_strat", r.n_strat, 0, 1024)
        _check_range("render.n_surface", r.n_surface, 0, 1024)
        _check_range("render.surface_std_min", r.surface_std_min, 0, 10)
        if r.n_strat + r.n_surface < 2:
            raise ConfigError("render.n_strat", "n_strat + n_surface must be >= 2")
        p = self.prior
        _check_choice("prior.kind", p.kind, ("sensor", "constant", "learned"))
        for name in ("sensor_a", "sensor_b", "sensor_z0"):
            _check_range(f"prior.{name}", getattr(p, name), 0, 10)
        _check_range("prior.scale", p.scale, 0, 100, lo_open=True)
        _check_range("prior.floor", p.floor, 0, 10, lo_open=True)
        _check_range("prior.constant", p.constant, 0, 10, lo_open=True)
        _check_range("prior.online_lr", p.online_lr, 0, 1)
        _check_range("prior.online_rays", p.online_rays, 1, 10_000_000)
        if p.online and p.kind != "learned":
            raise ConfigError("prior.online", "needs prior.kind=learned (a network to update)")
        t = self.tracking
        _check_range("tracking.iters", t.iters, 0, 10_000)
        _check_range("tracking.n_pixels", t.n_pixels, 1, 1_000_000)
        _check_range("tracking.lr", t.lr, 0, 1)
        _check_range("tracking.n_strat", t.n_strat, 0, 1024)
        _check_range("tracking.n_surface", t.n_surface, 0, 1024)
        if t.n_strat + t.n_surface < 2:
            raise ConfigError("tracking.n_strat", "n_strat + n_surface must be >= 2")
        _check_range("tracking.color_weight", t.color_weight, 0, 100)
        _check_range("tracking.edge", t.edge, 0, 1000)
        _check_range("tracking.max_loss_ratio", t.max_loss_ratio, 1, 1e6)
        _check_range("tracking.max_translation", t.max_translation, 0, 100, lo_open=True)
        _check_range("tracking.max_rotation_deg", t.max_rotation_deg, 0, 180, lo_open=True)
        _check_range("tracking.min_valid_pixels", t.min_valid_pixels, 1, 1_000_000)
        _check_range("tracking.lr_decay", t.lr_decay, 0, 1, lo_open=True)
        _check_choice("tracking.selector", t.selector, ("random", "keypoints"))
        _check_range("tracking.keypoint_lr_scale", t.keypoint_lr_scale, 0, 100, lo_open=True)
        _check_range("tracking.average_iters", t.average_iters, 0, t.iters)
        _check_choice("tracking.keypoint_solver", t.keypoint_solver, ("adam", "gauss_newton"))
        _check_range("tracking.gn_iters", t.gn_iters, 0, 1000)
        _check_range("tracking.gn_damping", t.gn_damping, 0, 1e6)
        _check_range("tracking.gn_max_step_m", t.gn_max_step_m, 0, 10, lo_open=True)
        _check_range("tracking.gn_max_step_deg", t.gn_max_step_deg, 0, 180, lo_open=True)
        _check_choice("tracking.motion_prior", t.motion_prior, ("velocity", "odometry"))
        _check_range("tracking.odometry_points", t.odometry_points, 0, 1, lo_open=True)
        _check_range("tracking.n_keypoints", t.n_keypoints, 1, 100_000)
        _check_range("tracking.min_keypoints", t.min_keypoints, 0, t.n_keypoints)
        _check_range("tracking.keypoint_threshold", t.keypoint_threshold, 0, 1)
        _check_range("tracking.keypoint_nms", t.keypoint_nms, 0, 100)
        _check_range("tracking.patch_size", t.patch_size, 1, 15)
        if t.patch_size % 2 == 0:
            raise ConfigError("tracking.patch_size", f"must be odd, got {t.patch_size}")
        _check_range("tracking.depth_weight", t.depth_weight, 0, 100)
        _check_range("tracking.icp_weight", t.icp_weight, 0, 100)
        _check_range("tracking.icp_keypoints", t.icp_keypoints, 1, 100_000)
        _check_range("tracking.icp_max_px", t.icp_max_px, 0, 10_000, lo_open=True)
        _check_range("tracking.icp_radius", t.icp_radius, 0, 10_000)
        _check_range("tracking.icp_trim", t.icp_trim, 0, 1, lo_open=True)
        _check_range("tracking.icp_keyframes", t.icp_keyframes, 0, 1000)
        _check_range("tracking.keypoint_max_depth_step", t.keypoint_max_depth_step, 0, 100)
        _check_range("tracking.keypoint_grid", t.keypoint_grid, 0, 1000)
        _check_range("tracking.init_min_inliers", t.init_min_inliers, 3, 100_000)
        _check_choice("tracking.init_method", t.init_method, ("pnp", "rigid"))
        _check_range("tracking.init_px", t.init_px, 0, 1000, lo_open=True)
        _check_range("tracking.init_threshold", t.init_threshold, 0, 10, lo_open=True)
        _check_range("tracking.lr_trans_ratio", t.lr_trans_ratio, 0, 100, lo_open=True)
        _check_range("tracking.icp_min_similarity", t.icp_min_similarity, -1, 1)
        f = self.refine
        _check_range("refine.every", f.every, 1, 10_000)
        _check_range("refine.views", f.views, 1, 100)
        _check_range("refine.steps", f.steps, 0, 10_000)
        _check_range("refine.lr", f.lr, 0, 1)
        _check_range("refine.rot_deg", f.rot_deg, 0, 90)
        _check_range("refine.trans_m", f.trans_m, 0, 10)
        _check_range("refine.scale", f.scale, 0, 1, lo_open=True)
        _check_range("refine.render_passes", f.render_passes, 1, 10)
        _check_choice("refine.train", f.train, ("detector", "all"))
        m = self.mapping
        _check_range("mapping.every", m.every, 1, 10_000)
        _check_range("mapping.iters", m.iters, 1, 100_000)
        _check_range("mapping.first_iters", m.first_iters, 1, 100_000)
        _check_range("mapping.n_pixels", m.n_pixels, 1, 10_000_000)
        _check_range("mapping.window", m.window, 0, 1000)
        _check_range("mapping.keyframe_every", m.keyframe_every, 1, 10_000)
        _check_range("mapping.current_ratio", m.current_ratio, 0, 1)
        _check_range("mapping.mid_ratio", m.mid_ratio, 0, 1)
        _check_range("mapping.fine_ratio", m.fine_ratio, m.mid_ratio, 1)
        for name in ("lr_mid", "lr_mid_joint", "lr_fine", "lr_coarse", "lr_color", "lr_decoder",
                     "lr_beta"):
            _check_range(f"mapping.{name}", getattr(m, name), 0, 10)
        _check_range("mapping.pose_lr", m.pose_lr, 0, 1)
        _check_range("mapping.color_weight", m.color_weight, 0, 100)
        _check_range("mapping.eikonal_weight", m.eikonal_weight, 0, 100)
        _check_range("mapping.eikonal_points", m.eikonal_points, 0, 10_000_000)
        _check_range("mapping.sdf_weight", m.sdf_weight, 0, 1e6)
        _check_range("mapping.sdf_band", m.sdf_band, 0, 10, lo_open=True)
        _check_range("mapping.sdf_rays", m.sdf_rays, 0, 10_000_000)
        _check_range("mapping.sdf_samples", m.sdf_samples, 0, 10_000)
        _check_range("mapping.min_render_std", m.min_render_std, 0, 10)
        _check_range("mapping.bounds_margin", m.bounds_margin, 0, 100)
        _check_range("mapping.min_valid_ratio", m.min_valid_ratio, 0, 1)
        _check_range("mapping.global_keyframes", m.global_keyframes, 0, 10_000)
        _check_range("mesh.voxel", self.mesh.voxel, 1e-3, 10)
        _check_range("mesh.depth_tol", self.mesh.depth_tol, 0, 10)
        _check_range("mesh.chunk", self.mesh.chunk, 1, 100_000_000)
        _check_range("mesh.free_space_tol", self.mesh.free_space_tol, 0, 10)
        _check_range("mesh.min_component", self.mesh.min_component, 0, 100_000_000)
        o = self.output
        _check_range("output.eval_views", o.eval_views, 0, 100_000)
        _check_range("output.eval_step", o.eval_step, 1, 64)
        _check_range("output.eval_strat", o.eval_strat, 0, 1024)
        _check_range("output.eval_surface", o.eval_surface, 0, 1024)
        if o.eval_strat + o.eval_surface < 2:
            raise ConfigError("output.eval_strat", "eval_strat + eval_surface must be >= 2")
        _check_range("output.eval_passes", o.eval_passes, 1, 10)
        _check_range("output.floater_tol", o.floater_tol, 0, 10, lo_open=True)
        _check_range("output.render_step", o.render_step, 1, 64)
        _check_range("output.threads", o.threads, 0, 256)
        _check_range("output.mesh_views", o.mesh_views, 0, 100)
        _check_range("output.n_renders", self.output.n_renders, 0, 10_000)
        _check_range("output.render_chunk", self.output.render_chunk, 1, 10_000_000)
        _check_range("output.render_strat", self.output.render_strat, 0, 1024)
        _check_range("output.render_surface", self.output.render_surface, 1, 1024)
        _check_range("output.checkpoint_every", o.checkpoint_every, 0, 10_000_000)
        _check_range("output.checkpoint_s", o.checkpoint_s, 0, 1e7)


# --- loading -----------------------------------------------------------------------------------
def load_config(path: str | Path | None = None, overrides: list[str] | None = None) -> SLAMConfig:
    """Defaults, then the YAML file ``path`` (which may ``inherit:`` another), then overrides."""
    data: dict = {}
    if path is not None:
        data = read_yaml(path)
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
    return cls(**kwargs)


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


def _check_choice(name: str, value, choices) -> None:
    if value not in choices:
        raise ConfigError(name, f"must be one of {list(choices)}, got {value!r}")


def _check_range(name, value, lo, hi, lo_open: bool = False) -> None:
    bad = value < lo or value > hi or (lo_open and value <= lo)
    if bad or (isinstance(value, float) and not math.isfinite(value)):
        lo_s = f"> {lo}" if lo_open else f">= {lo}"
        raise ConfigError(name, f"must be {lo_s} and <= {hi}, got {value!r}")
