"""ROS-free building blocks shared by every stage: geometry, the BEV grid, sensor data types and config."""
