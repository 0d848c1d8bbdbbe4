# Pseudo-label generation (selfsup_motion_ros.labels.config.LabelsConfig); values are the defaults.
# Paper thresholds and what the original code did: docs in selfsup_motion_ros/labels/config.py.
labels:
  flow:
    backend: dis            # dis (OpenCV DIS, CPU) | raft (torchvision, needs raft_weights)
    dis_preset: medium      # ultrafast | fast | medium
    scale: 0.5              # working resolution of the flow, which stays there (sampled at the points)
    max_width: 0            # px cap on the flow's working width (0 = scale alone)
    max_sweep_pixels: 800000  # a sweep's flows together take at most this many px: beyond, every image is shrunk by
                            #   2, 4 or 8 first (JPEGs decoded so; six 1920 x 1080 cameras: by 2); 0 = never
    raft_model: raft_large  # raft_small | raft_large
    raft_weights: ""        # local state-dict file, e.g. models/raft_large_C_T_SKHT_K_V2.pth; never downloaded
    raft_iters: 12
    device: cpu
    ego_prior: true         # seed DIS with the densified LiDAR ego flow (large flows of fast ego motion)
    ego_warp: true          #   as a warp: DIS measures the residual against the second image warped back by it
  ground:
    cell_size: 2.0          # coarse BEV cell [m]; ground height = low percentile per cell, interpolated
    percentile: 5.0
    max_height: 0.15        # ground band above the local ground [m]
    max_step: 0.25          # a cell this much above its neighbours' median (a car body) takes the median [m]
    min_points: 3
    object_height: 0.5      # ground-band points under something taller than this in their fine cell are an
    object_cell: 0.25       #   object's base, not ground [m]; object_height 0 = off
  mask:                     # pixel settings [px] are in each camera's own pixels, kept when its images are shrunk
    tau_2d: 5.0             # px per 0.5 s, scaled by the real image spacing (0.83 px at 12 Hz)
    tau_3d: 1.0             # m per 0.5 s, scaled likewise (0.17 m at 12 Hz)
    unseen: ignore          # ignore (excluded from both losses) | dynamic (original code) | static
    disagreement: ignore    # a point some cameras call dynamic and others static: ignore | dynamic (original code)
    lift_flow_noise: 0.5    # px; drop lift directions this flow error alone pushes past tau3D; 0 = paper's exact lift
    cone_ratio: 0.0         # original code: 4.0 forces the driving-axis cone |x| > 4|y| (base_link) dynamic; 0 = off
    pillar_vote: false      # original code: pillar static if > pillar_static_fraction of its points are
    pillar_static_fraction: 0.6
    ground_static: true
    occlusion_block: 16     # px; points hidden behind nearer points of their block are unseen by that camera; 0 = off
    silhouette_block: 8     # px; points on a depth silhouette (3 x 3 blocks 30 % + 0.5 m apart) are no evidence; 0 = off
    min_tau_2d: 0.0         # px floor of the scaled tau2D for noisy flow; 0 = paper
    refine_ego_motion: false  # refine each pair's second camera pose from the flow most points agree on (RANSAC PnP)
    refine_inlier_px: 4.0   #   px within which a point agrees
    refine_max_shift: 0.5   #   m; the largest correction used (how far off the rig's poses can be)
    refine_max_turn: 2.0    #   deg; the same for the rotation
    fit_frame_interval: true  # fit each pair's second exposure time to the flow of the ground (stamp jitter)
    max_interval_error: 0.03  #   a larger fit is not used [s]
    ego_flow_tolerance: 0.05  # the 2D residual must also exceed this fraction of the point's ego flow; 0 = paper
    object_vote: 0.7        # a BEV cluster of non-ground points is dynamic if this share of its labelled points is,
    object_cell: 0.25       #   else static, all of it (cells of object_cell m, 8-connected); 0 = off (paper)
    object_conflict: ignore  #   a cluster one camera calls dynamic and another static gets no label; vote = its points decide
  pieces:
    n_segments: 225         # SLIC segments per image (original: 80 px regions at 1600x900)
    scale: 0.25             # SLIC working resolution
    max_width: 0            # px cap on SLIC's working width (0 = scale alone)
    compactness: 10.0
    max_iter: 5
    occlusion_margin: 2.0   # drop piece points farther than d_min + this (BEV range from the LiDAR) [m]
    camera_overlap: 0.1     # merge pieces of two cameras sharing more than this fraction of the smaller one
    min_points: 4           # drop pieces with this many points or fewer
    max_static_fraction: 0.15
  window:
    frame_offsets: [0.0, -0.5, 0.5, 1.0]  # loss frames [s]: current, then the predicted set
    input_offsets: [-1.0, -0.5, 0.0]      # model input keyframes [s]
    stride: 0.5             # between windows' current sweeps [s]
    sweep_tolerance: 0.03   # [s]
    camera_tolerance: 0.06  # [s]
    camera_timeout: 0.5     # a camera without a usable pair this long after a sweep is left out [s]
    ego_x_range: [-0.76, 3.45]  # ego vehicle points removed, box in base_link [m] (paper: [-0.8, 0.8] x [-1.5, 2.5]
    ego_y_range: [-0.9, 0.9]    #   about nuScenes' LiDAR, x right, y forward; grown for the simulator's ego)
    label_margin: 16.0      # label points up to this far outside the grid crop [m]
    target_margin: 16.0     # the later loss frames keep points this far outside the grid, for the registration [m]
    max_backlog: 4          # more due windows than this waiting: the oldest are skipped (counted)
    max_sweeps: 200
    max_frames_per_camera: 40
    camera_delay: 0.0       # the camera driver stamps images this long after their exposure [s]
    rolling_shutter: 0.0    # rolling-shutter readout, first row to last [s]; a stamp is the middle row's; 0 = global
