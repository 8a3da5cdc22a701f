# Synthetic rooms of `neslam synth` (TUM layout, noisy + clean depth, GT mesh).
# What each value scored is in docs/measurements.md ("Preset synthetic").
inherit: default.yaml
dataset: synthetic
field:
  beta_init: 0.01  # kept fixed (mapping.lr_beta 0): a learned one grew to 2.5 cm here
tracking:
  selector: keypoints  # the NeSLAM system (--system neslam): best here at both noise levels
  motion_prior: odometry  # start each frame from OpenCV RGB-D odometry (on the prior's D)
  keypoint_solver: gauss_newton  # keypoint frames: three Gauss-Newton steps, not 8 Adam steps
  lr: 0.00025  # Adam walks a pose ~lr per step along a faint bias of the map's loss (as TUM's)
prior:
  kind: learned  # the depth completion net's D and S (fill_holes: its dense D)
mapping:
  window: 5
  surface_color_points: 4096  # colour at the observed surface; consistent colour across views
  surface_color_weight: 0.15
mesh:
  cull_frames: all  # every tracked frame decides what was seen: its completion is true surface here
