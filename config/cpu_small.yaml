# A CPU-sized configuration for this project's 2-core machines: the paper's method on the paper's 64 m square with
# 0.5 m cells (the paper: 0.25 m), a narrower STPN, small online batches and fast optical flow. The demo and the
# shipped checkpoint use it. Why 0.5 m: a step costs a quarter, and motion spans half as many cells, so the
# network learns it in far fewer windows (docs/method.md); the paper's grid is config/default.yaml's.
grid:
  cell_size: 0.5
model:
  encoder: pillars
  num_frames: 3
  frame_interval_s: 0.5
  width_mult: 0.25            # STPN channels x 0.25 (MotionNet: 1.0)
  head_speed_mps: 10.0        # one unit of head output = |horizon| x 10 m/s (model.heads.MotionHead)
  motion_state: true          # MotionNet's state head: cells it holds still predict zero motion
  state_threshold: 0.8        # a cell less likely than this to move predicts zero (validation scenes: docs/results.md)
loss:
  chamfer_max_distance: 2.0   # clip nearest-neighbour distances at 2 m (0 = paper Eq. 1; measured: docs/method.md)
  registration_weight: 1.0    # dynamic clusters registered by exhaustive search pull fast motion in from zero flow
  registration_norm: squared  # the pull grows with the error (measured against L1: docs/results.md)
  registration_average: cells # each cell counts once, so far objects take part (measured: docs/results.md)
  registration:
    still_mps: 0.5            # clusters registered slower than this are static, whatever optical flow said
    unlabelled_targets: true  # a far car no camera labelled in a later frame can still be matched there
  state_weight: 1.0           # the motion-state head learns moving vs still cells from those labels,
  state_registered_only: true # "moving" only where a registration found motion (docs/method.md)
labels:
  flow:
    dis_preset: ultrafast
    ego_warp: false           # with ultrafast DIS the warp costs moving recall (0.93 -> 0.87; docs/method.md)
    scale: 0.5
train:
  lr: 0.002                   # paper 0.008 at batch 64; smaller batches take a smaller step
  batch_size: 8
  epochs: 17                  # on the ~3,000-window data set of config/dataset.yaml: ~50,000 windows seen
  lr_step_epochs: 6
  checkpoint_every_steps: 100
  num_threads: 2
  crop_cells: 64              # train on 32 m x 32 m crops, predict on the whole 64 m grid
  augment: false              # rotations keep this small network from learning motion direction (docs/results.md)
  precision: auto             # bf16 where the CPU has it natively (AMX / AVX512-BF16), else fp32
  registration_workers: 1     # a process registers the first epoch's clusters beside the step (bench/bench_train.py)
promotion:
  # Online candidates are judged on three terms, each on its own (not worse in every one): across the 114
  # candidates of five rig-c demo runs the Chamfer term followed the moving cells' error, the static and rigidity
  # terms the static cells'; the Chamfer term alone served a candidate 14 % worse on static cells. Not the total:
  # the registration term, fitted to clusters the new rig's labels make, dominates it (docs/online.md).
  score_terms: [chamfer, static, rigidity]
  held_back_windows: 12       # of the 14 a 30 s bag holds back: scores on 6 were noisier
  old_domain_windows: 12      # with replay.source_path: not worse than the start on the old rig's windows either
replay:
  path: runs/demo/replay.sqlite
  max_windows: 2000
