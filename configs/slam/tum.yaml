# TUM RGB-D (Kinect v1, real, 640x480 -> run at 320x240 with --resolution 320x240).
inherit: default.yaml
dataset: tum
render:
  far: 5.0
tracking:
  # fr1 hand-held rotations outrun the constant-velocity guess. Random pixels on
  # tum_fr1_rpy_200 (320x240): ATE 37.1 cm / RPE-30 rotation 20.1 deg from that guess;
  # 5.10 cm / 3.42 deg from RGB-D odometry at this lr (6.73 cm at 5e-4), with a learned beta
  # (below). OpenCV odometry alone scores 3.78 cm here.
  motion_prior: odometry
  lr: 0.00025
  # Keypoint mode (tracking.selector=keypoints) only. L_ICP also ties each frame to the three
  # keyframes that see most of it, not only to the previous (drifted) frame, and pairs are
  # searched within 8 px of the projection: the odometry guess lands within a few pixels. At
  # GT poses, previous-frame pairs within 3 px of the true projection: 40 % at 24 px, 64 % at
  # 8 px (keyframe pairs 19 -> 45 %). Seeds 0 / 1 / 2,
  # sequential: ATE 2.71 / 2.96 / 2.89 cm, RPE-30 rotation 2.23 / 2.13 / 2.28 deg, against
  # 3.48 / 3.61 cm (s0 / s1) for the previous frame alone at 24 px, and random pixels
  # 3.64 / 2.59 / 3.42 cm, 3.10 / 2.52 / 2.82 deg.
  icp_keyframes: 3
  icp_radius: 8.0
  # 42 keypoints (378 rays, about random's 384) and refinement on every 6th keyframe: 60 frames
  # alone, 2.22 -> 2.03 s/frame (random pixels 1.81); 200 frames, seed 1: ATE 2.84 cm (2.96 at
  # 48 / every 3rd)
  n_keypoints: 42
refine:
  every: 6
mapping:
  window: 10  # large real scenes: ten active frames (Sec. IV-A)
  # beta stays at field.beta_init (see MappingConfig.lr_beta). Sequential, random pixels:
  # ATE 6.31 -> 3.21 / 2.72 cm (seeds 0 / 1), map depth L1 10.5 -> 6.6 / 8.7 cm; lr_beta 1e-4
  # scored 3.94 cm. (Another machine gives other figures for one seed: 3.64 / 2.59 cm.)
  lr_beta: 0.0
