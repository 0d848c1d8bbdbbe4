"""The synthetic nuScenes-like world (ROS-free): scene generation, ego and actor motion, LiDAR ray casting and
camera rendering. Entry point: ``selfsup_motion_ros.sim.scene.simulate_scene``."""
