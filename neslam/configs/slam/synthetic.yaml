# Synthetic rooms of `neslam synth` (TUM layout, noisy + clean depth, GT mesh).
inherit: default.yaml
dataset: synthetic
tracking:
  # start each frame from OpenCV RGB-D odometry: ATE 2.32 / 1.86 cm and RPE-30 rotation
  # 0.90 / 0.94 deg (seeds 0 / 1, 100-frame room) against 3.25 / 2.73 cm and 1.85 / 1.81 deg
  # from the constant-velocity guess
  motion_prior: odometry
  # keypoint frames take three Gauss-Newton steps (damping 3) instead of 8 Adam steps:
  # keypoints ATE 0.99 / 1.18 -> 0.74 / 0.75 cm (seeds 0 / 1; random pixels 1.24 / 1.43).
  # On tum_fr1_rpy_200 it did worse (TrackingConfig.keypoint_solver)
  keypoint_solver: gauss_newton
mapping:
  window: 5
