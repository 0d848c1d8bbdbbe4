"""Bag writing and reading through data/bag.py and the adapters: round trips in both storages, the project's
message types, latched /tf_static, bags of other tools (/odom), bag-info, and bad input."""

from __future__ import annotations

import argparse
import dataclasses

import cv2
import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from selfsup_motion_ros.commands import bag_info
from selfsup_motion_ros.core.geometry import se3, yaw_to_rotation
from selfsup_motion_ros.core.pose_buffer import PoseBuffer
from selfsup_motion_ros.core.topics import TopicsConfig
from selfsup_motion_ros.core.types import BoxSet, CameraCalibration, CameraFrame, Sweep, TrackedBox
from selfsup_motion_ros.data.bag import BagReader, BagWriter, project_typestore, read_bag
from selfsup_motion_ros.data.playback import recorded_topics

T0 = 1_700_000_000_000_000_000
MS = 1_000_000
K = np.array([[100.0, 0.0, 32.0], [0.0, 100.0, 24.0], [0.0, 0.0, 1.0]])


def topics_with_raw_back_camera() -> TopicsConfig:
    cams = tuple(dataclasses.replace(c, image_topic="/cam_back/image_raw", image_transport="raw")
                 if c.name == "cam_back" else c for c in TopicsConfig().cameras)
    return TopicsConfig(cameras=cams)


def smooth_image(seed: int) -> np.ndarray:
    """(48, 64, 3) uint8 RGB with smooth gradients, so JPEG round trips stay within a few grey levels."""
    y, x = np.mgrid[0:48, 0:64]
    return np.stack([x * 4, y * 5, (x + y + seed * 10) % 256], axis=-1).astype(np.uint8)


def scene():
    rng = np.random.default_rng(3)
    sweeps = [Sweep(T0 + i * 50 * MS, "lidar_top", rng.normal(size=(100, 4)).astype(np.float32),
                    ring=rng.integers(0, 32, 100).astype(np.uint16)) for i in range(10)]
    poses = [(s.stamp_ns, se3(yaw_to_rotation(0.01 * i), [i * 0.5, 0.0, 0.0])) for i, s in enumerate(sweeps)]
    calib = CameraCalibration(camera="cam_front", frame_id="cam_front", width=64, height=48, K=K,
                              D=np.zeros(5), distortion_model="plumb_bob")
    extrinsics = {"lidar_top": se3(None, [0.9, 0.0, 1.8]), "cam_front": se3(yaw_to_rotation(0.1), [1.7, 0.0, 1.5])}
    boxes = BoxSet(T0, "map", [
        TrackedBox("inst-1", "vehicle.car", se3(yaw_to_rotation(0.3), [10.0, 2.0, 0.8]), np.array([4.5, 1.9, 1.6]),
                   np.array([3.0, 0.5, 0.0])),
        TrackedBox("inst-2", "human.pedestrian.adult", se3(None, [5.0, -3.0, 0.9]), np.array([0.6, 0.7, 1.8]),
                   np.full(3, np.nan)),
    ])
    return sweeps, poses, calib, extrinsics, boxes


def write_scene(path, storage="mcap", jpeg=None):
    sweeps, poses, calib, extrinsics, boxes = scene()
    with BagWriter(path, storage=storage, topics=topics_with_raw_back_camera()) as bag:
        bag.write_static_transforms(extrinsics, stamp_ns=T0)
        for sweep, (stamp, T) in zip(sweeps, poses):
            bag.write_ego_pose(stamp_ns=stamp, T_map_base=T)
            bag.write_sweep(sweep)
        bag.write_camera_frame(CameraFrame(T0 + 10 * MS, "cam_front", "cam_front", smooth_image(1)))
        bag.write_camera_info(stamp_ns=T0 + 10 * MS, calibration=calib)
        bag.write_camera_frame(CameraFrame(T0 + 20 * MS, "cam_back", "cam_back", smooth_image(2)))
        if jpeg is not None:
            bag.write_jpeg(stamp_ns=T0 + 30 * MS, camera="cam_front_left", frame_id="cam_front_left", data=jpeg)
        bag.write_boxes(boxes)
        bag.set_custom_data("note", "unit test")
    return bag.counts


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_round_trip_core_objects(tmp_path, storage):
    jpeg = cv2.imencode(".jpg", smooth_image(3))[1].tobytes()
    path = tmp_path / "bag"
    counts = write_scene(path, storage, jpeg)
    assert counts["/lidar_top"] == 10 and counts["/tf"] == 10 and counts["/tf_static"] == 1
    sweeps, poses, calib, extrinsics, boxes = scene()
    got: dict[str, list] = {}
    with BagReader(path, topics=topics_with_raw_back_camera()) as reader:
        assert reader.custom_data == {"note": "unit test"}
        for msg in reader.messages():
            got.setdefault(msg.topic, []).append(msg)
        raw_jpeg = [m.data.tobytes() for _, _, m in reader.raw_messages(["/cam_front_left/image_rect_compressed"])]
    assert [m.stamp_ns for m in got["/lidar_top"]] == [s.stamp_ns for s in sweeps]
    for msg, sweep in zip(got["/lidar_top"], sweeps):
        assert msg.data.frame_id == "lidar_top" and msg.data.stamp_ns == sweep.stamp_ns
        np.testing.assert_array_equal(msg.data.points, sweep.points)
        np.testing.assert_array_equal(msg.data.ring, sweep.ring)
    for msg, (stamp, T) in zip(got["/tf"], poses):
        (tf,) = msg.data
        assert (tf.parent_frame, tf.child_frame, tf.stamp_ns) == ("map", "base_link", stamp)
        np.testing.assert_allclose(tf.T_parent_child, T, atol=1e-12)
    static = {t.child_frame: t for t in got["/tf_static"][0].data}
    for child, T in extrinsics.items():
        assert static[child].parent_frame == "base_link"
        np.testing.assert_allclose(static[child].T_parent_child, T, atol=1e-12)
    front = got["/cam_front/image_rect_compressed"][0].data
    assert (front.camera, front.frame_id, front.stamp_ns) == ("cam_front", "cam_front", T0 + 10 * MS)
    assert np.abs(front.image.astype(int) - smooth_image(1)).mean() < 3.0  # JPEG is lossy
    back = got["/cam_back/image_raw"][0].data
    assert back.camera == "cam_back"
    np.testing.assert_array_equal(back.image, smooth_image(2))
    assert raw_jpeg == [jpeg]
    info = got["/cam_front/camera_info"][0].data
    assert (info.camera, info.width, info.height, info.distortion_model) == ("cam_front", 64, 48, "plumb_bob")
    np.testing.assert_array_equal(info.K, K)
    (box_msg,) = got["/ground_truth/objects"]
    assert box_msg.data.stamp_ns == T0 and box_msg.data.frame_id == "map"
    for read, wrote in zip(box_msg.data.boxes, boxes.boxes):
        assert (read.instance_id, read.category) == (wrote.instance_id, wrote.category)
        np.testing.assert_allclose(read.T_frame_box, wrote.T_frame_box, atol=1e-12)
        np.testing.assert_array_equal(read.size, wrote.size)
        np.testing.assert_array_equal(read.velocity, wrote.velocity)  # NaN (unknown) stays NaN


def test_tf_static_is_latched_and_definitions_are_embedded(tmp_path):
    path = tmp_path / "bag"
    write_scene(path)
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    qos = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"]
           for t in meta["topics_with_message_count"]}
    assert qos["/tf_static"][0]["durability"] == "transient_local" and qos["/tf_static"][0]["depth"] == 1
    assert qos["/tf"][0]["durability"] == "volatile"
    recorded = recorded_topics(path)  # what the player reads: /tf_static is replayed latched
    assert recorded["/tf_static"].transient_local and not recorded["/lidar_top"].transient_local
    # A reader that knows nothing of the project's messages deserialises them from the definitions in the bag.
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.topic == "/ground_truth/objects"]
        (_, _, data), = reader.messages(connections=conns)
        msg = reader.deserialize(data, conns[0].msgtype)
    assert [o.instance_id for o in msg.objects] == ["inst-1", "inst-2"]
    assert msg.objects[0].size.x == 4.5  # x = length


def test_poses_from_bag_feed_a_pose_buffer(tmp_path):
    path = tmp_path / "bag"
    write_scene(path)
    buffer = PoseBuffer()
    for msg in read_bag(path, ["/tf", "/tf_static"]):
        buffer.add_transforms(msg.data, static=msg.topic == "/tf_static")
    T = buffer.lookup("map", "lidar_top", T0 + 25 * MS)  # between the poses at 0 and 50 ms
    yaw = 0.005  # halfway between yaw 0 and 0.01
    np.testing.assert_allclose(T[:3, 3], [0.25 + 0.9 * np.cos(yaw), 0.9 * np.sin(yaw), 1.8], atol=1e-9)


def test_other_tools_bag_with_odom(tmp_path):
    """A bag from another tool: Jazzy store only, /odom instead of /tf, a camera on an unconfigured topic."""
    store = get_typestore(Stores.ROS2_JAZZY)
    odom_t, header_t, time_t = (store.types[n] for n in (
        "nav_msgs/msg/Odometry", "std_msgs/msg/Header", "builtin_interfaces/msg/Time"))
    pose_t, pwc_t, twc_t, twist_t = (store.types[n] for n in (
        "geometry_msgs/msg/Pose", "geometry_msgs/msg/PoseWithCovariance", "geometry_msgs/msg/TwistWithCovariance",
        "geometry_msgs/msg/Twist"))
    point_t, quat_t, vec_t = (store.types[n] for n in (
        "geometry_msgs/msg/Point", "geometry_msgs/msg/Quaternion", "geometry_msgs/msg/Vector3"))
    comp_t = store.types["sensor_msgs/msg/CompressedImage"]
    path = tmp_path / "other_tool"
    with Writer(path, version=8, storage_plugin=StoragePlugin.SQLITE3) as writer:
        odom = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=store)
        cam = writer.add_connection("/front/compressed", "sensor_msgs/msg/CompressedImage", typestore=store)
        for i in range(3):
            stamp = T0 + i * 100 * MS
            hdr = header_t(stamp=time_t(sec=stamp // 10**9, nanosec=stamp % 10**9), frame_id="odom")
            msg = odom_t(header=hdr, child_frame_id="base_link",
                         pose=pwc_t(pose=pose_t(position=point_t(x=float(i), y=0.0, z=0.0),
                                                orientation=quat_t(x=0.0, y=0.0, z=0.0, w=1.0)),
                                    covariance=np.zeros(36)),
                         twist=twc_t(twist=twist_t(linear=vec_t(x=10.0, y=0.0, z=0.0), angular=vec_t(x=0, y=0, z=0)),
                                     covariance=np.zeros(36)))
            writer.write(odom, stamp, store.serialize_cdr(msg, "nav_msgs/msg/Odometry"))
        img = comp_t(header=header_t(stamp=time_t(sec=T0 // 10**9, nanosec=0), frame_id="front_optical"),
                     format="jpeg", data=np.frombuffer(cv2.imencode(".jpg", smooth_image(0))[1], np.uint8))
        writer.write(cam, T0, store.serialize_cdr(img, "sensor_msgs/msg/CompressedImage"))
    msgs = list(read_bag(path))
    odoms = [m.data for m in msgs if m.topic == "/odom"]
    assert [(t.parent_frame, t.child_frame, t.stamp_ns) for (t,) in odoms] == [
        ("odom", "base_link", T0 + i * 100 * MS) for i in range(3)]
    assert odoms[2][0].T_parent_child[0, 3] == 2.0
    (frame,) = [m.data for m in msgs if m.topic == "/front/compressed"]
    assert frame.camera == "front_optical" and frame.image.shape == (48, 64, 3)  # named by frame_id


def test_bag_info_prints_topics_counts_and_rates(tmp_path, capsys):
    path = tmp_path / "bag"
    write_scene(path)
    parser = argparse.ArgumentParser()
    bag_info.add_arguments(parser)
    assert bag_info.run(parser.parse_args([str(path)])) == 0
    out = capsys.readouterr().out
    lidar = next(line for line in out.splitlines() if line.startswith("/lidar_top"))
    assert lidar.split()[1:] == ["sensor_msgs/msg/PointCloud2", "10", "20.00"]
    assert "(0.450 s)" in out and "messages: 25" in out
    assert "selfsup_motion_msgs/msg/TrackedObjectArray" in out
    assert bag_info.run(parser.parse_args([str(tmp_path / "missing")])) == 1
    assert "bag not found" in capsys.readouterr().err


def test_bad_input_is_refused(tmp_path):
    path = tmp_path / "bag"
    write_scene(path)
    with pytest.raises(ValueError, match="already exists"):
        BagWriter(path)
    with pytest.raises(ValueError, match="storage"):
        BagWriter(tmp_path / "x", storage="rosbag1")
    with pytest.raises(ValueError, match="'cam_side' is not in the topic config"):
        with BagWriter(tmp_path / "unknown_camera") as bag:
            bag.write_camera_frame(CameraFrame(T0, "cam_side", "cam_side", smooth_image(0)))
    assert not (tmp_path / "unknown_camera").exists()  # an aborted bag leaves nothing behind
    with pytest.raises(ValueError, match="image_transport 'raw'"):
        with BagWriter(tmp_path / "raw_jpeg", topics=topics_with_raw_back_camera()) as bag:
            bag.write_jpeg(stamp_ns=T0, camera="cam_back", frame_id="cam_back", data=b"\xff\xd8\xff")
    with pytest.raises(ValueError, match=r"topics not in bag .*\['/nope'\]"):
        list(read_bag(path, ["/nope"]))
    with pytest.raises(FileNotFoundError):
        BagReader(tmp_path / "missing")


def test_project_typestore_has_the_projects_messages():
    store = project_typestore()
    for name in ("BevFlowGrid", "TrackedObject", "TrackedObjectArray"):
        assert f"selfsup_motion_msgs/msg/{name}" in store.types
    assert "tf2_msgs/msg/TFMessage" in store.types
    fields = [f[0] for f in store.fielddefs["selfsup_motion_msgs/msg/TrackedObject"][1]]
    assert fields == ["instance_id", "category", "pose", "size", "velocity"]


def test_unsupported_type_is_refused_by_messages_but_raw_works(tmp_path):
    store = get_typestore(Stores.ROS2_JAZZY)
    path = tmp_path / "chatter"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        hello = store.types["std_msgs/msg/String"](data="hi")
        writer.write(conn, T0, store.serialize_cdr(hello, "std_msgs/msg/String"))
    assert list(read_bag(path)) == []  # no convertible topics: nothing yielded
    with pytest.raises(ValueError, match="no conversion to core types"):
        list(read_bag(path, ["/chatter"]))
    with BagReader(path) as reader:
        assert [m.data for _, _, m in reader.raw_messages()] == ["hi"]


def test_ground_truth_adapter_both_flavours_share_one_wire_format():
    """rclpy's CDR of a TrackedObjectArray deserialises with the bag typestore, and back: the .msg files registered
    in rosbags match the colcon-built interface package."""
    from rclpy.serialization import deserialize_message, serialize_message

    from selfsup_motion_ros.adapters.ground_truth import (
        box_set_to_message, message_to_box_set, rclpy_ground_truth_types, rosbags_ground_truth_types,
    )
    from selfsup_motion_ros.adapters.msg_types import rclpy_message_types, rosbags_message_types

    *_, boxes = scene()
    store = project_typestore()
    name = "selfsup_motion_msgs/msg/TrackedObjectArray"
    rclpy_msg = box_set_to_message(boxes, types=rclpy_message_types(), gt_types=rclpy_ground_truth_types())
    from_rclpy = store.deserialize_cdr(serialize_message(rclpy_msg), name)
    rosbags_msg = box_set_to_message(boxes, types=rosbags_message_types(store),
                                     gt_types=rosbags_ground_truth_types(store))
    from_rosbags = deserialize_message(bytes(store.serialize_cdr(rosbags_msg, name)), type(rclpy_msg))
    for msg in (from_rclpy, from_rosbags):
        back = message_to_box_set(msg)
        assert back.stamp_ns == T0 and [b.instance_id for b in back.boxes] == ["inst-1", "inst-2"]
        np.testing.assert_allclose(back.boxes[0].T_frame_box, boxes.boxes[0].T_frame_box, atol=1e-12)
        np.testing.assert_array_equal(back.boxes[1].size, [0.6, 0.7, 1.8])
    with pytest.raises(ValueError, match="size must be 3 positive lengths"):
        bad = BoxSet(T0, "map", [TrackedBox("x", "vehicle.car", np.eye(4), np.array([4.0, 0.0, 1.0]))])
        box_set_to_message(bad, types=rosbags_message_types(store), gt_types=rosbags_ground_truth_types(store))
    with pytest.raises(ValueError, match="lacks message types"):
        rosbags_ground_truth_types(get_typestore(Stores.ROS2_JAZZY))
