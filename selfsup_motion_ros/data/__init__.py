"""Data on disk: ROS 2 bag reading and writing (rosbags, MCAP / sqlite3), the nuScenes-to-bag converter, and
ground-truth BEV motion from tracked boxes. ROS-free: messages are built and parsed through ``adapters``."""
