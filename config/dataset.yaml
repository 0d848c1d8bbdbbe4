# The training data set of the shipped checkpoint (selfsup-motion dataset, scripts/make_init_checkpoint.sh):
# the same labels as config/cpu_small.yaml, with a window every 0.2 s so that short scenes give many windows.
labels:
  flow:
    dis_preset: ultrafast
    ego_warp: false   # as config/cpu_small.yaml
    scale: 0.5
  mask:
    object_vote: 0.0  # per point, as the shipped checkpoint's labels were made (docs/method.md)
  window:
    stride: 0.2
