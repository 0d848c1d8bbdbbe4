# The synthetic nuScenes-like world (selfsup_motion_ros/sim). Lengths m, angles rad, durations s.
# Use: selfsup-motion simulate --config config/sim.yaml ...   (other sections keep their defaults)
sim:
  resolution: [800, 450]        # camera width, height in px (1600x900 is nuScenes' size); K follows from fov
  camera_rate_hz: 12.0
  start_stamp_ns: 1700000000000000000
  render_distance: 150.0        # cameras draw boxes up to this far; the ground to the horizon
  jpeg_quality: 90
  world:
    block_size: 90.0            # road lattice spacing
    lane_width: 3.5
    lanes: 2                    # per direction, right-hand traffic
    bike_lane: 1.6
    parking: 2.4
    sidewalk: 4.5
    cars: 22                    # moving actors per 10 s of scene, placed near the ego's route
    trucks: 5                   # ~30% of them become buses
    cyclists: 8
    pedestrians: 30
    parked_fill: 0.6            # fraction of parking strips with parked cars
    pole_spacing: 18.0
    clutter_per_100m: 6.0       # bicycle racks and bins on sidewalks (cones, barriers sit in parking gaps)
    terrain_amplitude: 0.6      # gentle slope: sinusoid amplitude and wavelength
    terrain_wavelength: 220.0
    bump_amplitude: 0.03        # small unevenness
    bump_wavelength: 4.0
    spawn_radius: 40.0
  ego:
    size: [4.08, 1.73, 1.1]     # body box up to the bonnet line, seen by the roof LiDAR
    box_offset_x: 1.34          # box centre ahead of base_link (rear axle)
    cruise_min: 7.0
    max_speed: 15.0
    accel: 1.8
    decel: 2.5
    stop_rate: 0.6              # stop-and-go stops per 10 s
    stop_duration: [1.5, 3.5]
    lane: 0
    turn_probability: 0.4
  lidar:
    frame_id: lidar_top
    mount: {translation: [0.943713, 0.0, 1.84023], rpy: [0.0, 0.0, -1.5707963267948966]}   # x right, y forward
    rate_hz: 20.0
    beams: 32
    elevation_min: -0.5352924815866609   # -30.67 deg
    elevation_max: 0.18622663118779495   # +10.67 deg
    azimuth_steps: 1085
    min_range: 0.3
    max_range: 80.0
    range_noise: 0.02
    dropout: 0.03
  cameras:                      # body mount (x = viewing direction); fov horizontal; phase of the first frame
    - {name: cam_front, mount: {translation: [1.70, 0.016, 1.51], rpy: [0.0, 0.0, 0.0]}, fov: 1.2217304763960306, phase: 0.004}
    - {name: cam_front_left, mount: {translation: [1.52, 0.495, 1.51], rpy: [0.0, 0.0, 0.9599310885968813]}, fov: 1.2217304763960306, phase: 0.0125}
    - {name: cam_front_right, mount: {translation: [1.55, -0.493, 1.50], rpy: [0.0, 0.0, -0.9599310885968813]}, fov: 1.2217304763960306, phase: 0.021}
    - {name: cam_back, mount: {translation: [0.03, 0.003, 1.58], rpy: [0.0, 0.0, 3.141592653589793]}, fov: 1.9198621771937625, phase: 0.0295}
    - {name: cam_back_left, mount: {translation: [1.04, 0.485, 1.59], rpy: [0.0, 0.0, 1.9198621771937625]}, fov: 1.2217304763960306, phase: 0.038}
    - {name: cam_back_right, mount: {translation: [1.01, -0.481, 1.56], rpy: [0.0, 0.0, -1.9198621771937625]}, fov: 1.2217304763960306, phase: 0.0465}
