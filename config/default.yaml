# Defaults of every section; copy and edit for another vehicle. Keys not given keep the built-in defaults.
grid:
  x_range: [-32.0, 32.0]     # m, in base_link
  y_range: [-32.0, 32.0]
  z_range: [-3.0, 2.0]
  cell_size: 0.25            # m -> a 256 x 256 grid
topics:
  lidar: lidar_top
  tf: tf
  tf_static: tf_static
  odom: odom
  clock: clock
  ground_truth: ground_truth/objects
  map_frame: map
  base_frame: base_link
  cameras:
    - {name: cam_front, image_topic: cam_front/image_rect_compressed, info_topic: cam_front/camera_info}
    - {name: cam_front_left, image_topic: cam_front_left/image_rect_compressed, info_topic: cam_front_left/camera_info}
    - {name: cam_front_right, image_topic: cam_front_right/image_rect_compressed, info_topic: cam_front_right/camera_info}
    - {name: cam_back, image_topic: cam_back/image_rect_compressed, info_topic: cam_back/camera_info}
    - {name: cam_back_left, image_topic: cam_back_left/image_rect_compressed, info_topic: cam_back_left/camera_info}
    - {name: cam_back_right, image_topic: cam_back_right/image_rect_compressed, info_topic: cam_back_right/camera_info}
