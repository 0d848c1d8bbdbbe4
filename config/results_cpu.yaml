# The results page's configuration (docs/results.md): config/cpu_small.yaml's model and labels on the paper's 64 m
# square, with 0.5 m cells (128 x 128) so that every ablation variant gets ~300 steps in ~4 min on 2 cores (at the
# paper's 0.25 m a step takes 2.6x longer). The evaluation protocol is unchanged apart from its 8-cell border (4 m).
grid:
  x_range: [-32.0, 32.0]
  y_range: [-32.0, 32.0]
  z_range: [-3.0, 2.0]
  cell_size: 0.5
model:
  encoder: pillars
  num_frames: 3
  frame_interval_s: 0.5
  width_mult: 0.25
loss:
  chamfer_form: symmetric_squared  # named, so the page is the same whatever the default; row mc+pr-l1 has the other
labels:
  flow:
    dis_preset: ultrafast
    scale: 0.5
train:
  lr: 0.002
  batch_size: 4
  epochs: 11                  # 3 training scenes of 20 s = 108 windows -> 27 steps an epoch, ~300 steps
  lr_step_epochs: 6
  checkpoint_every_steps: 100
  background_weight: 0.05     # supervised baseline only: MotionNet's 0.005 relies on its motion-state head to
                              #   zero static cells; without one, 300 steps at 0.005 left static cells at 0.9 m
  num_threads: 2
