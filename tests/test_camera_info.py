"""CameraInfo <-> CameraCalibration on rclpy and rosbags messages."""

from __future__ import annotations


import numpy as np
import pytest

from selfsup_motion_ros.adapters.camera_info import calibration_to_camera_info, camera_info_to_calibration
from selfsup_motion_ros.adapters.msg_types import rosbags_message_types
from selfsup_motion_ros.core.types import CameraCalibration

K = np.array([[1266.4, 0.0, 816.3], [0.0, 1266.4, 491.5], [0.0, 0.0, 1.0]])
D = np.array([-0.05, 0.01, 0.0, 0.0, 0.001])


def _calibration(**overrides) -> CameraCalibration:
    fields = dict(camera="cam_front", frame_id="cam_front", width=1600, height=900, K=K, D=D,
                  distortion_model="plumb_bob")
    return CameraCalibration(**{**fields, **overrides})


def test_round_trip_without_p_fills_k_zero(types):
    msg = calibration_to_camera_info(_calibration(), stamp_ns=2_000_000_001, types=types)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (2, 1)
    np.testing.assert_array_equal(np.asarray(msg.r).reshape(3, 3), np.eye(3))
    calib = camera_info_to_calibration(msg)
    assert (calib.camera, calib.frame_id, calib.width, calib.height) == ("cam_front", "cam_front", 1600, 900)
    assert calib.distortion_model == "plumb_bob"
    np.testing.assert_array_equal(calib.K, K)
    np.testing.assert_array_equal(calib.D, D)
    np.testing.assert_array_equal(calib.P, np.hstack([K, np.zeros((3, 1))]))


def test_round_trip_keeps_p_and_camera_name(types):
    P = np.hstack([K, np.array([[10.0], [0.0], [0.0]])])
    msg = calibration_to_camera_info(_calibration(P=P, D=np.zeros(0), distortion_model=""), stamp_ns=0, types=types)
    calib = camera_info_to_calibration(msg, camera="front")
    assert calib.camera == "front" and calib.D.shape == (0,)
    np.testing.assert_array_equal(calib.P, P)


def test_zero_p_reads_as_none(types):
    msg = calibration_to_camera_info(_calibration(), stamp_ns=0, types=types)
    msg.p = np.zeros(12)
    assert camera_info_to_calibration(msg).P is None


def test_bad_camera_info(types):
    msg = calibration_to_camera_info(_calibration(), stamp_ns=0, types=types)
    msg.k = np.zeros(9)
    with pytest.raises(ValueError, match="'cam_front' has an all-zero K"):
        camera_info_to_calibration(msg)
    msg = calibration_to_camera_info(_calibration(), stamp_ns=0, types=types)
    msg.width = 0
    with pytest.raises(ValueError, match="image size 0x900"):
        camera_info_to_calibration(msg)
    for field, index, value in (("k", 0, np.nan), ("k", 4, np.inf), ("d", 1, np.nan), ("p", 2, -np.inf)):
        msg = calibration_to_camera_info(_calibration(), stamp_ns=0, types=types)
        values = np.asarray(getattr(msg, field), dtype=np.float64).copy()
        values[index] = value
        setattr(msg, field, values)
        with pytest.raises(ValueError, match=f"non-finite values in {field.upper()}"):
            camera_info_to_calibration(msg)
    msg = calibration_to_camera_info(_calibration(), stamp_ns=0, types=types)
    msg.k = np.array([-1266.4, 0.0, 816.3, 0.0, 1266.4, 491.5, 0.0, 0.0, 1.0])
    with pytest.raises(ValueError, match="focal lengths fx -1266.4"):
        camera_info_to_calibration(msg)
    with pytest.raises(ValueError, match="non-zero"):
        calibration_to_camera_info(_calibration(K=np.zeros((3, 3))), stamp_ns=0, types=types)
    with pytest.raises(ValueError, match=r"P of shape \(3, 3\)"):
        calibration_to_camera_info(_calibration(P=K), stamp_ns=0, types=types)


def test_rosbags_cdr_round_trip(jazzy_typestore):
    store = jazzy_typestore
    msg = calibration_to_camera_info(_calibration(), stamp_ns=5, types=rosbags_message_types(store))
    cdr = store.serialize_cdr(msg, "sensor_msgs/msg/CameraInfo")
    calib = camera_info_to_calibration(store.deserialize_cdr(cdr, "sensor_msgs/msg/CameraInfo"))
    np.testing.assert_array_equal(calib.K, K)
    np.testing.assert_array_equal(calib.D, D)
