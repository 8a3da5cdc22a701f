# TUM RGB-D (Kinect v1, real, 640x480 -> run at 320x240 with --resolution 320x240).
inherit: default.yaml
dataset: tum
render:
  far: 5.0
tracking:
  # fr1 hand-held rotations outrun the constant-velocity guess. Random pixels on
  # tum_fr1_rpy_200 (320x240): ATE 37.1 cm / RPE-30 rotation 20.1 deg from that guess;
  # 5.10 cm / 3.42 deg from RGB-D odometry at this lr (6.73 cm at 5e-4). OpenCV odometry
  # alone scores 3.78 cm here: the map's correction still adds error on this sequence.
  motion_prior: odometry
  lr: 0.00025
mapping:
  window: 10  # large real scenes: ten active frames (Sec. IV-A)
