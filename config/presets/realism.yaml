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
# What the user of such a rig knows and sets for labelling (selfsup-motion label --preset realism): its driver
# latency and readout; that its stamps and poses are off by more than the flow's accuracy, so each pair's second
# pose is refined from the flow (2 px inliers); and the flow's noise floor on its images (static points' residual
# 0.5-0.75 px median per camera on an all-static scene, where the tests called 13-34 % of them moving per camera).
# docs/method.md, the realism items: with these, dynamic precision >= 0.8 and moving recall >= 0.85 on four scenes
# and < 0.5 % of an all-static scene's points dynamic.
labels:
  window:
    camera_delay: 0.020
    rolling_shutter: 0.030
  mask:
    refine_ego_motion: true
    refine_inlier_px: 2.0
    min_tau_2d: 1.2
