# neslam bench: every method on every dataset, one table.
#   neslam bench --config configs/bench.yaml --out runs/bench
# Relative paths are read from the working directory (the checkout's root for these).
cache: runs/bench_cache   # synthetic scenes are generated here once and reused
reference: odometry       # "time ratio" = s/frame divided by this method's, same dataset
repeats: 1                # >1 reruns each row for the spread of its total time
rpe_delta: 30             # frames
mesh_points: 100000       # surface samples for Acc / Comp
mesh_threshold: 0.05      # m, Comp-ratio threshold
device: cpu
seed: 0

datasets:
  - name: synth_room
    synth: {frames: 100, width: 320, height: 240, seed: 0, noise: default}
  - name: synth_room_heavy
    synth: {frames: 100, width: 320, height: 240, seed: 0, noise: heavy}
  - name: tum_fr1_rpy
    path: ../shared/data/tum_fr1_rpy_200
    resolution: [320, 240]
    optional: true          # skipped with a note where the sample is not installed
  # - name: my_sequence     # any TUM / Replica / ScanNet folder
  #   path: /data/my_sequence
  #   resolution: [320, 240]

methods:
  - {name: odometry, type: odometry, options: {type: rgbd, mode: frame}}
  - {name: odometry_kf, type: odometry, options: {type: rgbd, mode: keyframe}}
  - {name: odometry_icp, type: odometry, options: {type: depth, mode: frame}}
  - {name: orb, type: orb}
  - {name: orb_refine, type: orb, options: {refine_window: 5}}
  - {name: colmap, type: colmap, options: {subsample: 2, max_images: 100, max_runtime: 240}}
  - {name: tsdf_gt, type: tsdf, poses: gt, options: {voxel_size: 0.02}}
  # fused at a tracker's poses: only where a GT mesh can score the result
  - {name: tsdf_odometry, type: tsdf, poses: odometry, options: {voxel_size: 0.02},
     datasets: [synth_room, synth_room_heavy]}
  - {name: tsdf_orb, type: tsdf, poses: orb, options: {voxel_size: 0.02},
     datasets: [synth_room, synth_room_heavy]}
  # The neural system, when neslam.slam is importable, and the Table VI ablations as
  # config overrides; a flag the system does not have yet gives a "not available" row.
  - {name: neslam, type: neslam, datasets: [synth_room, tum_fr1_rpy]}
  # the synthetic and TUM presets start tracking from RGB-D odometry; this row does not
  - {name: "neslam, velocity guess", type: neslam, set: ["tracking.motion_prior=velocity"],
     datasets: [synth_room, tum_fr1_rpy]}
  - {name: "neslam + D_theta", type: neslam, set: ["prior.kind=learned"], datasets: [synth_room]}
  - {name: "w/o D_theta", type: neslam, set: ["prior.kind=sensor"], datasets: [synth_room]}
  - {name: "w/o SDF", type: neslam, set: ["field.sdf=false"], datasets: [synth_room]}
  # tracking rows (random pixels vs keypoints and their ablations): configs/bench_tracking.yaml
  - {name: "neslam keypoints", type: neslam, set: ["tracking.selector=keypoints"],
     datasets: [synth_room, tum_fr1_rpy]}
