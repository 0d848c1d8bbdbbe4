# Rig preset "rig-b": another vehicle than nuScenes' (selfsup-motion simulate --preset rig-b, demo --preset rig-b).
# A 64-beam LiDAR at 10 Hz on a lower roof (1.55 m), with REP 103 axes (x forward) and its own frame and topic names,
# three 1280 x 720 cameras at 10 Hz (front and both sides, 90 deg each, none to the back), other camera names and
# topics. Only rig facts: the model, losses and training come from the config file it is combined with.
sim:
  resolution: [1280, 720]
  camera_rate_hz: 10.0
  lidar:
    frame_id: velodyne
    mount: {translation: [1.10, 0.0, 1.55], rpy: [0.0, 0.0, 0.0]}
    rate_hz: 10.0
    beams: 64
    elevation_min: -0.4363323129985824   # -25 deg
    elevation_max: 0.2617993877991494    # +15 deg
    azimuth_steps: 1800
  cameras:
    - {name: camera_front, mount: {translation: [1.85, 0.0, 1.40], rpy: [0.0, 0.0, 0.0]}, fov: 1.5707963267948966, phase: 0.013}
    - {name: camera_left, mount: {translation: [1.20, 0.80, 1.35], rpy: [0.0, 0.0, 1.5707963267948966]}, fov: 1.5707963267948966, phase: 0.046}
    - {name: camera_right, mount: {translation: [1.20, -0.80, 1.35], rpy: [0.0, 0.0, -1.5707963267948966]}, fov: 1.5707963267948966, phase: 0.079}
topics:
  lidar: points
  cameras:
    - {name: camera_front, image_topic: camera_front/image_raw/compressed, info_topic: camera_front/camera_info}
    - {name: camera_left, image_topic: camera_left/image_raw/compressed, info_topic: camera_left/camera_info}
    - {name: camera_right, image_topic: camera_right/image_raw/compressed, info_topic: camera_right/camera_info}
