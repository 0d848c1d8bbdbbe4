# The training data set of the shipped checkpoint (selfsup-motion dataset, scripts/make_init_checkpoint.sh):
# the same labels as config/cpu_small.yaml, with a window every 0.2 s so that short scenes give many windows.
labels:
  flow:
    dis_preset: ultrafast
    ego_warp: false   # as config/cpu_small.yaml
    scale: 0.5
  window:
    stride: 0.2
