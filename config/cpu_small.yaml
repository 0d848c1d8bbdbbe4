# A CPU-sized configuration for this project's 2-core machines: the paper's method and grid, a narrower STPN,
# small online batches and fast optical flow. The demo, the results page and the shipped checkpoint use it.
model:
  encoder: pillars
  num_frames: 3
  frame_interval_s: 0.5
  width_mult: 0.25            # STPN channels x 0.25 (MotionNet: 1.0)
  head_speed_mps: 10.0        # one unit of head output = |horizon| x 10 m/s (model.heads.MotionHead)
labels:
  flow:
    dis_preset: ultrafast
    scale: 0.5
train:
  lr: 0.002                   # paper 0.008 at batch 64; smaller batches take a smaller step
  batch_size: 8
  epochs: 17                  # on the ~3,000-window data set of config/dataset.yaml: ~50,000 windows seen
  lr_step_epochs: 6
  checkpoint_every_steps: 100
  num_threads: 2
  crop_cells: 96              # train on 24 m x 24 m crops, predict on the whole 64 m grid
  augment: true
  precision: auto             # bf16 where the CPU has it natively (AMX / AVX512-BF16), else fp32
replay:
  path: runs/demo/replay.sqlite
  max_windows: 2000
