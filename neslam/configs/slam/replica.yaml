# Replica (NICE-SLAM layout, synthetic rooms, 1200x680).
inherit: default.yaml
dataset: replica
render:
  far: 8.0
mapping:
  window: 5
