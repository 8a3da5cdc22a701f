# TUM RGB-D (Kinect v1, real, 640x480 -> run at 320x240 with --resolution 320x240).
# What each value scored is in docs/measurements.md ("Preset tum").
inherit: default.yaml
dataset: tum
render:
  far: 5.0
tracking:
  motion_prior: odometry  # hand-held rotations outrun the constant-velocity guess
  odometry_points: 0.07  # OpenCV's default: 1.0 gives the same frame-to-frame error here
  lr: 0.00025
  keypoint_lr_scale: 2.0  # fixed keypoint pixels take a larger step without jitter
  color_weight: 0.0  # auto-exposed colour, taken a few ms before its depth frame
mapping:
  window: 10  # large real scenes: ten active frames (Sec. IV-A)
