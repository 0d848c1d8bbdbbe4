"""Training: the replay buffer (labeler -> trainer hand-off), atomic versioned checkpoints, the trainer.

Submodules are imported explicitly (``from selfsup_motion_ros.training.replay_buffer import ReplayBuffer``); this
package file imports nothing, so that ``core.config`` can use the replay buffer's config section without loading torch.
"""
