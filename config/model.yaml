# Model and loss sections (selfsup_motion_ros.model.config.ModelConfig / LossConfig); defaults follow the paper.
model:
  encoder: pillars              # pillars (paper) | occupancy (MotionNet: 13 binary height bins, use 5 frames at 0.2 s)
  num_frames: 3                 # input sweeps, oldest first; the last is the current sweep
  frame_interval_s: 0.5         # input sweep spacing [s]
  pillar_channels: 32
  max_points_per_pillar: 20
  height_bin_size: 0.4          # occupancy only [m]
  width_mult: 1.0               # STPN channel multiplier (1.0 = MotionNet, ~7.9M parameters)
  horizons_s: [0.5, 1.0, -0.5]  # predicted displacement horizons [s]; negative = backward
  remove_ego_points: true
  ego_x_range: [-1.5, 2.5]      # ego-vehicle box in base_link axes [m] (paper: [-0.8,0.8] x [-1.5,2.5] in LiDAR axes)
  ego_y_range: [-0.8, 0.8]
  head_speed_mps: 0.0           # one unit of head output = |horizon| x this speed (0 = plain metres)
  device: cpu                   # cpu | cuda[:N]

loss:
  frames: [1, 2, -1]            # predicted frames used by the losses, in frame_interval_s steps
  frame_interval_s: 0.5
  chamfer_form: symmetric_squared  # symmetric_squared (paper Eq. 1) | forward_l1 (original code: one direction, L1)
  chamfer_reduction: mean       # mean per direction | sum (Eq. 1 literally)
  chamfer_max_distance: 0.0     # > 0 clips nearest-neighbour distances at this many metres (0 = Eq. 1)
  masked_chamfer: true          # false: plain Chamfer on all points, no static term
  chamfer_weight: 1.0           # lambda_mc; a weight of 0 switches its loss off
  static_weight: 1.0            # L_static inside L_mc
  rigidity_weight: 0.1          # lambda_pr
  temporal_weight: 0.4          # lambda_tc
  smooth_weight: 0.0            # neighbourhood smoothness (supplement ablation)
  smooth_neighbours: 8
