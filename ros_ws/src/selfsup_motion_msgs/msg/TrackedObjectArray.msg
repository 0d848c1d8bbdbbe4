# Ground-truth boxes at one instant (every LiDAR sweep for simulated data, keyframes for nuScenes).

std_msgs/Header header            # frame map, stamp of the sweep or keyframe the boxes belong to
TrackedObject[] objects
