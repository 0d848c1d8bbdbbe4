# One ground-truth 3D box with a persistent identity, in the frame of the enclosing array's header.

string instance_id                # persistent across the scene (nuScenes instance token, or simulator id)
string category                   # nuScenes-style category, e.g. "vehicle.car", "human.pedestrian.adult"
geometry_msgs/Pose pose           # box centre and orientation
geometry_msgs/Vector3 size        # box extent in metres: x = length, y = width, z = height
geometry_msgs/Vector3 velocity    # linear velocity of the box centre in m/s, in the header frame
