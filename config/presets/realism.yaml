# Realism preset "realism": what real recordings add to the simulator's clean sensor data (selfsup-motion simulate
# --preset realism; combine with a rig preset: --preset rig-b --preset realism). Values of a typical automotive rig:
# images stamped on arrival 20 ms after exposure (+-5 ms), a 30 ms rolling-shutter readout, a wide lens' barrel
# distortion left in the images (CameraInfo D carries it), auto exposure, and localisation noise on /tf.
sim:
  realism:
    camera_stamp_offset: 0.020
    camera_stamp_jitter: 0.005
    rolling_shutter: 0.030
    rolling_shutter_bands: 64          # 0.47 ms a band: about per-row exposure (a band renders only its rows)
    distortion: [-0.28, 0.08, 0.0005, -0.0003, 0.0]
    exposure_jitter: 0.08
    pose_noise_m: 0.03
    pose_noise_deg: 0.1
