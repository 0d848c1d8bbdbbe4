# The online system: the bag player, the labeler (windows -> replay buffer), the trainer (fine-tunes, reviews and
# serves checkpoints) and the predictor (publishes BEV motion, hot-reloads what the trainer serves), one process each.
#   here:                     selfsup-motion launch launch/online.launch.yaml [--bag BAG] [--record OUT] [--arg NAME:=VALUE]
#   where ROS 2 is installed: ros2 launch selfsup_motion_ros online.launch.yaml [bag:=BAG] [namespace:=car1]
# Node parameters are in config/online_params.yaml; the shared sections (grid, model, labels, train, replay,
# promotion) in config_file, which the three worker nodes are given here, once.
launch:
- arg: {name: bag, default: bags/generated/heldout-101, description: "the bag to replay"}
- arg: {name: namespace, default: "", description: "namespace of the whole system (e.g. car1): every topic moves under it"}
- arg: {name: params_file, default: "$(find-pkg-share selfsup_motion_ros)/config/online_params.yaml"}
# The shared sections (grid, model, labels, train, replay, promotion) of the labeler, trainer and predictor.
- arg: {name: config_file, default: "$(find-pkg-share selfsup_motion_ros)/config/cpu_small.yaml",
        description: "the shared config of the labeler, trainer and predictor"}
- arg: {name: run_dir, default: runs/demo, description: "the replay buffer and checkpoints of this system (one per vehicle)"}
# The nodes work on message stamps, not on their clock; rclpy's time source, woken by every /clock message, starved
# the nodes' executors on 2 cores, so they keep the wall clock by default. With use_sim_time they follow the
# player's clock in their namespace (/clock:=clock: the same /clock in the root namespace).
- arg: {name: use_sim_time, default: "false"}
- arg: {name: record, default: "false", description: "also record the outputs and diagnostics"}
- arg: {name: record_out, default: $(var run_dir)/recorded, description: "the MCAP bag directory to record to"}
# Read by `selfsup-motion launch` (ros2 launch has no use for them).
- arg: {name: ready_timeout_s, default: "180.0", description: "time the nodes may take to be ready before the player starts [s]"}
- arg: {name: linger_s, default: "4.0", description: "after the player ends, time the others keep running [s]"}
- arg: {name: single_process, default: "false", description: "every node in one process"}
- group:
  - push-ros-namespace: {namespace: $(var namespace)}
  # niceness: the predictor keeps its latency on 2 cores; labeler and trainer take what CPU is left. A worker that
  # dies is started again (the trainer resumes from its newest checkpoint) while the predictor keeps serving.
  - node:
      pkg: selfsup_motion_ros
      exec: recorder
      name: recorder
      if: $(var record)
      launch-prefix: nice -n 5
      sigterm_timeout: 90.0
      param: [{from: $(var params_file)}, {name: out, value: $(var record_out)}]
  - node:
      pkg: selfsup_motion_ros
      exec: labeler
      name: labeler
      launch-prefix: nice -n 10
      respawn: "true"
      respawn_delay: 2.0
      respawn_max_retries: 3
      sigterm_timeout: 90.0
      param: [{from: $(var params_file)}, {name: use_sim_time, value: $(var use_sim_time)},
              {name: config_file, value: $(var config_file)}, {name: buffer_path, value: $(var run_dir)/replay.sqlite}]
      remap: [{from: /clock, to: clock}]
  - node:
      pkg: selfsup_motion_ros
      exec: trainer
      name: trainer
      launch-prefix: nice -n 15
      respawn: "true"
      respawn_delay: 2.0
      respawn_max_retries: 3
      sigterm_timeout: 90.0
      # candidates in checkpoints/ (the trainer resumes from them); what the predictor may serve in serving/
      param: [{from: $(var params_file)}, {name: use_sim_time, value: $(var use_sim_time)},
              {name: config_file, value: $(var config_file)}, {name: buffer_path, value: $(var run_dir)/replay.sqlite},
              {name: checkpoint_dir, value: $(var run_dir)/checkpoints},
              {name: serving_dir, value: $(var run_dir)/checkpoints/serving}]
      remap: [{from: /clock, to: clock}]
  - node:
      pkg: selfsup_motion_ros
      exec: predictor
      name: predictor
      respawn: "true"
      respawn_delay: 2.0
      respawn_max_retries: 3
      sigterm_timeout: 90.0
      # only candidates that scored not worse on held-back windows
      param: [{from: $(var params_file)}, {name: use_sim_time, value: $(var use_sim_time)},
              {name: config_file, value: $(var config_file)},
              {name: checkpoint, value: $(var run_dir)/checkpoints/serving}]
      remap: [{from: /clock, to: clock}]
  # The player makes /clock (under the namespace: <namespace>/clock) and ends the run at the end of its passes.
  - node:
      pkg: selfsup_motion_ros
      exec: bag_player
      name: bag_player
      on_exit: shutdown
      sigterm_timeout: 90.0
      param: [{from: $(var params_file)}, {name: bag, value: $(var bag)}]
