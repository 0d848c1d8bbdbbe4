# Parameters of the online system's nodes (launch/online.launch.yaml), in ROS params-file form: `/**/NODE` gives
# them to that node in any namespace. Every parameter is in docs/parameters.md. The file paths of a system (replay
# buffer, checkpoints) come from the launch file's run_dir argument, so that two systems do not share them; the
# shared config file of the labeler, trainer and predictor from its config_file argument.
/**/bag_player:
  ros__parameters:
    # Half speed: on 2 cores, the cameras + labelling + training + prediction need about twice real time.
    rate: 0.5
    # The bag again and again, so that the trainer gets its steps: 8 passes of a 30 s bag at 0.5x are 8 minutes.
    loop: true
    passes: 8
    clock_hz: 100.0
/**/labeler:
  ros__parameters:
    scene: heldout-101
    num_threads: 1
    label_passes: 1             # later passes of the loop are in the buffer already: their CPU goes to training
/**/trainer:
  ros__parameters:
    batch_size: 2
    # Fine-tuning from the shipped checkpoint (measured on two rigs in docs/online.md): the offline fine-tune's
    # rate; the registration term at a fifth of its offline weight (fitted again and again on one scene's clusters,
    # it pulled fast objects off their motion); the motion-state head kept as trained (one scene's registrations
    # find too few movers for its pseudo states, and it learned to hold fast cars still). On motorways keep
    # registration_scale 1: there the registration carries the fast motion the clipped Chamfer cannot follow.
    lr: 0.0005
    # Every weight pulled back toward the starting checkpoint's after each step (1 / (lr x 100) = 20 steps' time
    # constant): fine-tuned 300 steps on one rig-c scene, the old rig's fast cells got 19-52 % worse without it and
    # 0-5 % with it (docs/online.md, "The anchor, the judged terms and the forgetting check").
    anchor_decay: 100.0
    registration_scale: 0.2
    state_scale: 0.0
    min_windows: 2
    checkpoint_period_s: 20.0   # each candidate is reviewed (three scorings of the held-back windows, ~4 s here)
    max_steps_per_s: 1.0        # leaves CPU to the predictor
    num_threads: 1
/**/predictor:
  ros__parameters:
    reload_period_s: 2.0
    # The rate follows the predictor's own measured compute time: as many predictions per second as keep 60 % of
    # one core busy, at most 10 Hz (diagnostics rate_limit_hz), so 10 Hz wherever a prediction takes 60 ms or less
    # (~50 ms on 2 cores beside the labeler and trainer on the default bag); the learners, reniced, take the rest.
    max_rate_hz: 10.0
    cpu_share: 0.6
    num_threads: 1
    precision: fp32
    runtime: auto               # torch (contiguous / channels-last) or ONNX Runtime: the fastest on the first real input
/**/recorder:
  ros__parameters:
    topics:
      - motion/bev_flow:selfsup_motion_msgs/msg/BevFlowGrid
      - motion/speed:nav_msgs/msg/OccupancyGrid
      - motion/moving:nav_msgs/msg/OccupancyGrid
      - motion/arrows:visualization_msgs/msg/MarkerArray
      - motion/flow_image:sensor_msgs/msg/Image
      - /diagnostics:diagnostic_msgs/msg/DiagnosticArray
