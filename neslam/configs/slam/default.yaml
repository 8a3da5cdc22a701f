# NeSLAM defaults: exactly the dataclass defaults of neslam/slam/config.py (a test checks it).
# Dataset configs inherit this file and change only what differs. Any value can be overridden on
# the command line: neslam run DATA --set mapping.iters=40 --set tracking.lr=0.002
# tracking.lr: 0 = per-dataset value (neslam.slam.config.TRACKING_LR);
# mapping.window: 0 = per-dataset value (5 room-size, 10 large scenes).
dataset: auto
seed: 0
device: cpu
mode: parallel
mapping_only: false
threads: 1
field: {}
decoder_weights: ''
render:
  near: 0.1
  far: 6.0
  n_strat: 32
  n_surface: 16
  surface_std_min: 0.03
prior:
  kind: sensor
  sensor_a: 0.0012
  sensor_b: 0.0019
  sensor_z0: 0.4
  scale: 1.0
  floor: 0.01
  constant: 0.02
  online: false
  online_lr: 1.0e-05
  online_rays: 1024
tracking:
  iters: 8
  n_pixels: 384
  n_strat: 8
  n_surface: 16
  lr: 0.0
  color_weight: 0.15
  edge: 8
  max_loss_ratio: 3.0
  max_translation: 0.15
  max_rotation_deg: 15.0
  min_valid_pixels: 30
  lr_decay: 1.0
  lr_trans_ratio: 1.0
  motion_prior: velocity
  odometry_points: 1.0
  average_iters: 0
  keypoint_solver: adam
  gn_iters: 3
  gn_damping: 3.0
  gn_max_step_m: 0.02
  gn_max_step_deg: 1.0
  selector: random
  keypoint_lr_scale: 1.0
  n_keypoints: 32
  min_keypoints: 12
  keypoint_threshold: 0.005
  keypoint_nms: 3
  patch_loss: true
  keypoint_max_depth_step: 0.0
  keypoint_grid: 0
  patch_size: 3
  depth_weight: 0.35
  icp_weight: 0.2
  icp_keypoints: 150
  icp_radius: 8.0
  icp_max_px: 24.0
  icp_trim: 0.5
  icp_keyframes: 3
  icp_min_similarity: 0.3
  init_from_keypoints: true
  init_method: rigid
  init_min_inliers: 15
  init_threshold: 0.02
  init_px: 3.0
refine:
  enabled: true
  every: 6
  views: 1
  steps: 3
  lr: 0.0003
  rot_deg: 5.0
  trans_m: 0.05
  scale: 0.5
  render_passes: 2
  warped_prior: true
  train: detector
mapping:
  every: 5
  iters: 15
  first_iters: 60
  n_pixels: 512
  window: 0
  keyframe_every: 5
  global_keyframes: 0
  current_ratio: 0.0
  mid_ratio: 0.4
  fine_ratio: 0.6
  lr_mid: 0.05
  lr_mid_joint: 0.05
  lr_fine: 0.05
  lr_coarse: 0.05
  lr_color: 0.05
  lr_decoder: 0.005
  lr_beta: 0.005
  pose_lr: 0.0  # bundle adjustment of the window's keyframe poses; 0 = off
  color_weight: 0.3
  eikonal_weight: 0.1
  eikonal_points: 1024
  sdf_weight: 10.0
  sdf_band: 0.1
  sdf_rays: 512
  sdf_samples: 16
  min_render_std: 0.05
  bounds_margin: 0.5
  min_valid_ratio: 0.02
mesh:
  voxel: 0.03
  cull: true
  depth_tol: 0.1
  free_space_tol: 0.05
  min_component: 100
  chunk: 65536
output:
  eval_views: 50
  eval_step: 8
  eval_strat: 16
  eval_surface: 16
  eval_passes: 2
  floater_tol: 0.05
  n_renders: 3
  render_step: 2
  mesh_views: 4
  render_strat: 8
  render_surface: 16
  render_chunk: 4096
  mesh: true
  threads: 0
