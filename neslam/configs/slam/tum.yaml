# TUM RGB-D (Kinect v1, real, 640x480; run at 320x240 unless --resolution says otherwise).
# What each value scored is in docs/measurements.md ("Preset tum").
inherit: default.yaml
dataset: tum
resolution: 320x240  # sized for a 2-core CPU; the README's TUM figures are at this size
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
prior:
  fill_holes: false  # the learned prior (--system neslam) denoises; Kinect holes stay holes
