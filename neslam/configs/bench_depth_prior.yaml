# Issue 4 end to end: NeSLAM with and without the depth completion network D_theta.
#   neslam bench --config configs/bench_depth_prior.yaml --out runs/bench_depth_prior
# "w/o D_theta" maps raw sensor depth with the sensor-model S (the paper's ablation (a));
# "with D_theta" maps the network's dense D and learned S (prior.kind=learned).
cache: runs/bench_cache
reference: "w/o D_theta"
repeats: 1
rpe_delta: 30
mesh_points: 100000
mesh_threshold: 0.05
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
    optional: true

methods:
  - {name: "w/o D_theta", type: neslam, set: ["prior.kind=sensor"]}
  - {name: "with D_theta", type: neslam, set: ["prior.kind=learned"]}
