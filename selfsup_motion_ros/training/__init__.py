"""Training: the replay buffer (labeler -> trainer hand-off), atomic versioned checkpoints, the trainer.

Submodules are imported explicitly (``from selfsup_motion_ros.training.replay_buffer import ReplayBuffer``); this
package file imports nothing, so that ``training.config`` (the sections the composed ``Config`` takes) loads
without torch.
"""
