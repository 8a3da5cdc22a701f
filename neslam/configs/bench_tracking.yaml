# Issue 5: the keypoint tracker beside the core's random-pixel tracker, and the Table VI
# ablations of its parts, on one machine in one run.
#   neslam bench --config configs/bench_tracking.yaml --out runs/bench_tracking
# Meshes are off (tracking rows); Depth L1 / PSNR still come from the rendered frames.
cache: runs/bench_cache
reference: "random pixels"
repeats: 1
rpe_delta: 30
mesh_points: 100000
mesh_threshold: 0.05
device: cpu
seed: 0

datasets:
  - name: synth_room
    synth: {frames: 100, width: 320, height: 240, seed: 0, noise: default}
  - name: tum_fr1_rpy
    path: ../shared/data/tum_fr1_rpy_200
    resolution: [320, 240]
    optional: true

methods:
  - {name: "random pixels", type: neslam, set: ["tracking.selector=random", "output.mesh=false"]}
  - {name: "keypoints", type: neslam, set: ["tracking.selector=keypoints", "output.mesh=false"]}
  # the synthetic preset's keypoint frames take Gauss-Newton steps; the same with Adam's
  - {name: "keypoints, Adam", type: neslam,
     set: ["tracking.selector=keypoints", "tracking.keypoint_solver=adam", "output.mesh=false"]}
  - {name: "w/o refinement", type: neslam,
     set: ["tracking.selector=keypoints", "refine.enabled=false", "output.mesh=false"]}
  - {name: "w/o patch-wise loss", type: neslam,
     set: ["tracking.selector=keypoints", "tracking.patch_loss=false", "output.mesh=false"]}
  # the keypoint initialisation is the ICP term's closed-form minimiser: off with it
  - {name: "w/o ICP loss", type: neslam,
     set: ["tracking.selector=keypoints", "tracking.icp_weight=0",
           "tracking.init_from_keypoints=false", "output.mesh=false"]}
  # The synthetic and TUM presets start each frame from RGB-D odometry (so do the rows
  # above); the same two trackers from the constant-velocity guess instead:
  - {name: "random pixels, velocity guess", type: neslam,
     set: ["tracking.selector=random", "tracking.motion_prior=velocity", "output.mesh=false"]}
  - {name: "keypoints, velocity guess", type: neslam,
     set: ["tracking.selector=keypoints", "tracking.motion_prior=velocity", "output.mesh=false"]}
