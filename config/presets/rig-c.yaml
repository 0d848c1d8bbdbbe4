# Rig preset "rig-c": a vehicle whose only LiDAR sits low on the front bumper (selfsup-motion simulate --preset
# rig-c, demo --preset rig-c). A 32-beam LiDAR at 10 Hz, +-16.6 deg, 0.6 m above base_link and 3.5 m ahead of it,
# just ahead of the body, REP 103 axes (x forward), frame `os_sensor`, topic `/points`: it sees the sides of cars
# instead of their roofs, and its own body hides what lies behind it. Three 1280 x 720 cameras at 10 Hz (front and both
# sides, 90 deg each, none to the back) named front / left / right. Only rig facts: the model, losses and training
# come from the config file it is combined with.
sim:
  resolution: [1280, 720]
  camera_rate_hz: 10.0
  lidar:
    frame_id: os_sensor
    mount: {translation: [3.5, 0.0, 0.6], rpy: [0.0, 0.0, 0.0]}
    rate_hz: 10.0
    beams: 32
    elevation_min: -0.2897246558310587   # -16.6 deg
    elevation_max: 0.2897246558310587    # +16.6 deg
    azimuth_steps: 1024
  cameras:
    - {name: front, mount: {translation: [1.85, 0.0, 1.40], rpy: [0.0, 0.0, 0.0]}, fov: 1.5707963267948966, phase: 0.013}
    - {name: left, mount: {translation: [1.20, 0.80, 1.35], rpy: [0.0, 0.0, 1.5707963267948966]}, fov: 1.5707963267948966, phase: 0.046}
    - {name: right, mount: {translation: [1.20, -0.80, 1.35], rpy: [0.0, 0.0, -1.5707963267948966]}, fov: 1.5707963267948966, phase: 0.079}
topics:
  lidar: points
  cameras:
    - {name: front, image_topic: front/image_raw/compressed, info_topic: front/camera_info}
    - {name: left, image_topic: left/image_raw/compressed, info_topic: left/camera_info}
    - {name: right, image_topic: right/image_raw/compressed, info_topic: right/camera_info}
