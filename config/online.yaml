# selfsup-motion launch config/online.yaml [--bag BAG] [--record OUT]
# The online system: the bag player, the labeler (windows -> replay buffer), the trainer (fine-tunes and writes
# checkpoints) and the predictor (publishes BEV motion, hot-reloads the trainer's checkpoints), as four processes.
# Shared sections (grid, model, labels, train, replay) come from the config_file each node names.
launch:
  processes: [player, labeler, trainer, predictor]
  # The nodes work on message stamps, not on their clock; rclpy's time source, woken by every /clock message, starved
  # the nodes' executors on 2 cores, so they keep the wall clock here (set true for tools that need bag time).
  use_sim_time: false
  linger_s: 4.0
  shutdown_timeout_s: 90.0
  # The predictor keeps its latency on 2 cores; labeler and trainer take what CPU is left.
  nice: {labeler: 10, trainer: 15, recorder: 5}
  # A node that dies is restarted (the trainer resumes from its newest checkpoint) while the predictor keeps
  # serving; after max_restarts, or for a node set to shutdown (the player, the recorder), the system stops.
  on_failure: {labeler: restart, trainer: restart, predictor: restart}
  max_restarts: 3
  restart_backoff_s: 2.0
player:
  ros__parameters:
    bag: bags/generated/heldout-101
    # Half speed: on 2 cores, six 800x450 cameras + labelling + training + prediction need about twice real time.
    rate: 0.5
    # The bag again and again, so that the trainer gets its steps: 8 passes of a 30 s bag at 0.5x are 8 minutes.
    loop: true
    passes: 8
    clock_hz: 100.0
labeler:
  ros__parameters:
    config_file: config/cpu_small.yaml
    buffer_path: runs/demo/replay.sqlite
    scene: heldout-101
    num_threads: 1
    label_passes: 1             # later passes of the loop are in the buffer already: their CPU goes to training
trainer:
  ros__parameters:
    config_file: config/cpu_small.yaml
    buffer_path: runs/demo/replay.sqlite
    checkpoint_dir: runs/demo/checkpoints         # candidates (the trainer resumes from them)
    serving_dir: runs/demo/checkpoints/serving    # what the predictor may serve (promotion: in the config_file)
    batch_size: 2
    min_windows: 2
    checkpoint_period_s: 20.0   # each candidate is reviewed (three scorings of the held-back windows, ~4 s here)
    max_steps_per_s: 1.0        # leaves CPU to the predictor
    num_threads: 1
predictor:
  ros__parameters:
    config_file: config/cpu_small.yaml
    checkpoint: runs/demo/checkpoints/serving     # only candidates that scored not worse on held-back windows
    reload_period_s: 2.0
    # One prediction takes ~0.2 s here: at every sweep the worker would always be busy and each sweep would also
    # wait for the one before it; 2 Hz (the 0.5 s keyframe spacing of real time) leaves it idle between sweeps.
    max_rate_hz: 2.0
    num_threads: 1
    precision: fp32
