# TUM RGB-D (Kinect v1, real, 640x480 -> run at 320x240 with --resolution 320x240).
inherit: default.yaml
dataset: tum
render:
  far: 5.0
tracking:
  # fr1 hand-held rotations outrun the constant-velocity guess (random pixels lose track:
  # 37 cm ATE on tum_fr1_rpy_200); from RGB-D odometry the map only corrects, so a small lr
  motion_prior: odometry
  lr: 0.00025
mapping:
  window: 10  # large real scenes: ten active frames (Sec. IV-A)
