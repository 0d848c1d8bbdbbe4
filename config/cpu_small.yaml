# A CPU-sized configuration for this project's 2-core machines: the paper's method and grid, a narrower STPN,
# small online batches and fast optical flow. The demo, the results page and the shipped checkpoint use it.
model:
  encoder: pillars
  num_frames: 3
  frame_interval_s: 0.5
  width_mult: 0.25            # STPN channels x 0.25 (MotionNet: 1.0)
labels:
  flow:
    dis_preset: ultrafast
    scale: 0.5
train:
  lr: 0.002                   # paper 0.008 at batch 64; smaller batches take a smaller step
  batch_size: 4
  epochs: 8
  lr_step_epochs: 4
  checkpoint_every_steps: 50
  num_threads: 2
replay:
  path: runs/demo/replay.sqlite
  max_windows: 2000
