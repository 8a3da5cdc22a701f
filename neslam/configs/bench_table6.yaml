# The paper's Table VI: the ablations of NeSLAM's parts, each row over three seeds, with
# mean ± std per (dataset, method) in results.md / results.json ("summary").
#   neslam bench --config configs/bench_table6.yaml --out runs/bench_table6
# "full" is the keypoint tracker with the depth completion network D_theta; each lettered
# row takes one part away from it. "NICE-SLAM-like": random-pixel tracking, sensor depth.
# Time ratios are against "full" on the same dataset and seed. 7 rows x 3 datasets x 3
# seeds = 63 NeSLAM runs: spread them with --workers N, or take one pass with --seeds 0.
cache: runs/bench_cache
reference: "full"
repeats: 1
rpe_delta: 30
mesh_points: 100000
mesh_threshold: 0.05
device: cpu
seeds: [0, 1, 2]

datasets:
  - name: synth_room
    synth: {frames: 100, width: 320, height: 240, seed: 0, noise: default}
  - name: synth_room_heavy
    synth: {frames: 100, width: 320, height: 240, seed: 0, noise: heavy}
  - name: tum_fr1_rpy_mid
    path: ../shared/data/tum_fr1_rpy_mid
    resolution: [320, 240]
    optional: true

methods:
  # system: neslam = keypoint tracking on D_theta's (D, S) (neslam/configs/systems/)
  - {name: "full", type: neslam, system: neslam}
  # (a) raw sensor depth with the sensor model S instead of D_theta's dense depth
  - {name: "(a) w/o D_theta", type: neslam, system: neslam, set: ["prior.kind=sensor"]}
  # (b) occupancy field: maps with the rendering losses alone
  - {name: "(b) w/o SDF", type: neslam, system: neslam, set: ["field.sdf=false"]}
  - {name: "(c) w/o refinement", type: neslam, system: neslam, set: ["refine.enabled=false"]}
  - {name: "(d) w/o patch loss", type: neslam, system: neslam, set: ["tracking.patch_loss=false"]}
  # (e) the keypoint initialisation is the ICP term's closed-form minimiser: off with it
  - {name: "(e) w/o ICP", type: neslam, system: neslam,
     set: ["tracking.icp_weight=0", "tracking.init_from_keypoints=false"]}
  - {name: "NICE-SLAM-like", type: neslam, system: nice-slam}
