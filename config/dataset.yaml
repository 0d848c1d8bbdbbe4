# The training data set of the shipped checkpoint (selfsup-motion dataset, scripts/make_init_checkpoint.sh):
# the labels of config/cpu_small.yaml without the objects vote (as they were made for the shipped checkpoint),
# the later loss frames kept labels.window.target_margin (16 m) beyond the grid, with a window every 0.2 s so that
# short scenes give many windows. The training stages before the margin cut them back (loss.target_margin: 0).
labels:
  flow:
    dis_preset: ultrafast
    ego_warp: false   # as config/cpu_small.yaml
    scale: 0.5
  mask:
    object_vote: 0.0  # per point (docs/method.md)
  window:
    stride: 0.2
