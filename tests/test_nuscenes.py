"""The nuScenes converter on a tiny nuScenes-format dataset written here, following the devkit's table schema:
one scene, 2 keyframes with intermediate sweeps, real JPEGs, .pcd.bin files, annotations; counts, identical JPEG
bytes, poses, size order, velocity, and the skip / error cases."""

from __future__ import annotations

import hashlib
import json
import re

import cv2
import numpy as np
import pytest
import yaml

from selfsup_motion_ros import cli
from selfsup_motion_ros.core.geometry import rotation_to_quat, se3, yaw_to_rotation
from selfsup_motion_ros.data.bag import BagReader
from selfsup_motion_ros.data.nuscenes import NuScenesError, NuScenesTables, convert_nuscenes, convert_scene

VERSION = "v1.0-mini"
SCENE = "scene-0001"
T0_US = 1532402927647951
LOG = "n015-2018-07-24-11-22-45+0800"
R_BASE_LIDAR = yaw_to_rotation(-np.pi / 2)
# Optical frame (x right, y down, z forward) of a camera looking along +x (front) or -x (back) of base_link.
R_BASE_CAM = {"CAM_FRONT": np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]),
              "CAM_BACK": np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])}
K = [[25.0, 0.0, 16.0], [0.0, 25.0, 12.0], [0.0, 0.0, 1.0]]


def token(*parts) -> str:
    return hashlib.md5("/".join(map(str, parts)).encode()).hexdigest()


def wxyz(R: np.ndarray) -> list[float]:
    x, y, z, w = rotation_to_quat(R)
    return [float(w), float(x), float(y), float(z)]


def ego_T(t_us: int) -> np.ndarray:
    """Ego pose at t: driving along +x at 2 m/s from (100, 200), heading 0.1 rad."""
    dt = (t_us - T0_US) * 1e-6
    return se3(yaw_to_rotation(0.1), [100.0 + 2.0 * dt, 200.0, 0.0])


def chain(records):
    for i, r in enumerate(records):
        r["prev"] = records[i - 1]["token"] if i else ""
        r["next"] = records[i + 1]["token"] if i + 1 < len(records) else ""


def write_tiny_nuscenes(root):
    """A v1.0-mini directory with one 0.5 s scene; returns what was written, for the checks."""
    rng = np.random.default_rng(7)
    tables = {name: [] for name in ("log", "scene", "sample", "sample_data", "ego_pose", "calibrated_sensor", "sensor",
                                    "sample_annotation", "instance", "category", "attribute", "visibility", "map")}
    tables["log"].append({"token": token("log"), "logfile": LOG, "vehicle": "n015", "date_captured": "2018-07-24",
                          "location": "singapore-onenorth"})
    tables["visibility"].append({"token": "4", "level": "v80-100", "description": "visibility of whole object is "
                                 "between 80 and 100%"})
    samples = [{"token": token("sample", i), "timestamp": T0_US + i * 500_000, "scene_token": token("scene")}
               for i in range(2)]
    chain(samples)
    tables["sample"] = samples
    tables["scene"].append({"token": token("scene"), "log_token": token("log"), "nbr_samples": 2,
                            "first_sample_token": samples[0]["token"], "last_sample_token": samples[1]["token"],
                            "name": SCENE, "description": "tiny test scene"})
    sensors = {"LIDAR_TOP": "lidar", "CAM_FRONT": "camera", "CAM_BACK": "camera", "RADAR_FRONT": "radar"}
    for channel, modality in sensors.items():
        tables["sensor"].append({"token": token("sensor", channel), "channel": channel, "modality": modality})
    calib = {
        "LIDAR_TOP": ([0.943713, 0.0, 1.84023], R_BASE_LIDAR, []),
        "CAM_FRONT": ([1.70079, 0.0159, 1.51095], R_BASE_CAM["CAM_FRONT"], K),
        "CAM_BACK": ([0.0283, 0.0035, 1.5791], R_BASE_CAM["CAM_BACK"], K),
        "RADAR_FRONT": ([3.412, 0.0, 0.5], np.eye(3), []),
    }
    for channel, (t, R, intrinsic) in calib.items():
        tables["calibrated_sensor"].append({"token": token("calib", channel), "sensor_token": token("sensor", channel),
                                            "translation": t, "rotation": wxyz(R), "camera_intrinsic": intrinsic})
    stamps = {"LIDAR_TOP": [T0_US + i * 50_000 for i in range(11)],                 # 20 Hz, keyframes i = 0, 10
              "CAM_FRONT": [T0_US + 10_000 + round(j * 500_000 / 6) for j in range(7)],  # 12 Hz, keyframes j = 0, 6
              "CAM_BACK": [T0_US + 30_000 + round(j * 500_000 / 6) for j in range(7)],
              "RADAR_FRONT": [T0_US + 5_000, T0_US + 505_000]}
    written = {"lidar": {}, "jpeg": {}}
    for channel, times in stamps.items():
        records = []
        for i, t in enumerate(times):
            key = i in (0, len(times) - 1)
            folder = "samples" if key else "sweeps"
            ext = {"lidar": "pcd.bin", "camera": "jpg", "radar": "pcd"}[sensors[channel]]
            filename = f"{folder}/{channel}/{LOG}__{channel}__{t}.{ext}"
            path = root / filename
            path.parent.mkdir(parents=True, exist_ok=True)
            if channel == "LIDAR_TOP":
                pts = np.c_[rng.normal(0, 10, (50, 3)), rng.uniform(0, 255, 50), rng.integers(0, 32, 50)]
                path.write_bytes(pts.astype("<f4").tobytes())
                written["lidar"][filename] = pts.astype(np.float32)
            elif sensors[channel] == "camera":
                img = np.full((24, 32, 3), (i * 30) % 256, np.uint8)
                img[:, : 4 + i] = (255, 0, 0)
                data = cv2.imencode(".jpg", img)[1].tobytes()
                path.write_bytes(data)
                written["jpeg"][filename] = data
            # Keyframes point to their sample; sweeps to the sample that follows closest in time (schema.md).
            sample = samples[0] if i == 0 else samples[1]
            ego_token = token("ego", channel, t)
            T = ego_T(t)
            tables["ego_pose"].append({"token": ego_token, "timestamp": t, "rotation": wxyz(T[:3, :3]),
                                       "translation": T[:3, 3].tolist()})
            cam = sensors[channel] == "camera"
            records.append({"token": token("sd", channel, t), "sample_token": sample["token"],
                            "ego_pose_token": ego_token, "calibrated_sensor_token": token("calib", channel),
                            "timestamp": t, "fileformat": {"lidar": "pcd", "camera": "jpg", "radar": "pcd"}[
                                sensors[channel]], "is_key_frame": key,
                            "height": 24 if cam else 0, "width": 32 if cam else 0, "filename": filename})
        chain(records)
        tables["sample_data"] += records
    for name in ("vehicle.car", "human.pedestrian.adult"):
        tables["category"].append({"token": token("cat", name), "name": name, "description": name})
    car_anns = [{"token": token("ann", "car", i), "sample_token": samples[i]["token"],
                 "instance_token": token("inst", "car"), "visibility_token": "4", "attribute_tokens": [],
                 "translation": [120.0 + i * 1.0, 205.0, 1.0], "size": [1.9, 4.6, 1.7],
                 "rotation": wxyz(yaw_to_rotation(0.2)), "num_lidar_pts": 12, "num_radar_pts": 0} for i in range(2)]
    chain(car_anns)
    ped = {"token": token("ann", "ped"), "sample_token": samples[1]["token"], "instance_token": token("inst", "ped"),
           "visibility_token": "4", "attribute_tokens": [], "translation": [110.0, 198.0, 0.9],
           "size": [0.6, 0.7, 1.8], "rotation": wxyz(np.eye(3)), "num_lidar_pts": 3, "num_radar_pts": 0}
    chain([ped])
    tables["sample_annotation"] = car_anns + [ped]
    tables["instance"] = [
        {"token": token("inst", "car"), "category_token": token("cat", "vehicle.car"), "nbr_annotations": 2,
         "first_annotation_token": car_anns[0]["token"], "last_annotation_token": car_anns[1]["token"]},
        {"token": token("inst", "ped"), "category_token": token("cat", "human.pedestrian.adult"),
         "nbr_annotations": 1, "first_annotation_token": ped["token"], "last_annotation_token": ped["token"]},
    ]
    (root / VERSION).mkdir(parents=True)
    for name, rows in tables.items():
        (root / VERSION / f"{name}.json").write_text(json.dumps(rows, indent=0))
    written["stamps"] = stamps
    return written


@pytest.fixture
def tiny(tmp_path):
    root = tmp_path / "nuscenes"
    return root, write_tiny_nuscenes(root)


def read_all(bag):
    out: dict[str, list] = {}
    with BagReader(bag) as reader:
        for msg in reader.messages():
            out.setdefault(msg.topic, []).append(msg)
        jpegs = [m.data.tobytes() for _, _, m in reader.raw_messages(["/cam_front/image_rect_compressed"])]
        custom = reader.custom_data
    return out, jpegs, custom


def test_converts_every_sweep_frame_pose_and_box(tiny, tmp_path):
    root, written = tiny
    (report,) = convert_nuscenes(root, VERSION, tmp_path / "bags", progress=False)
    assert report.skipped == [] and report.channels_left_out == ["RADAR_FRONT"]
    assert report.counts == {"/tf_static": 1, "/lidar_top": 11, "/tf": 25, "/ground_truth/objects": 2,
                             "/cam_front/image_rect_compressed": 7, "/cam_front/camera_info": 7,
                             "/cam_back/image_rect_compressed": 7, "/cam_back/camera_info": 7}
    got, jpegs, custom = read_all(tmp_path / "bags" / SCENE)
    assert json.loads(custom["nuscenes_conversion"])["counts"] == report.counts
    # LiDAR: every .pcd.bin at its microsecond stamp, points and ring unchanged.
    lidar_files = sorted(f for f in written["lidar"])
    assert [m.stamp_ns for m in got["/lidar_top"]] == [t * 1000 for t in written["stamps"]["LIDAR_TOP"]]
    by_stamp = {int(f.rsplit("__", 1)[1].split(".")[0]) * 1000: written["lidar"][f] for f in lidar_files}
    for msg in got["/lidar_top"]:
        assert msg.data.frame_id == "lidar_top"
        np.testing.assert_array_equal(msg.data.points, by_stamp[msg.stamp_ns][:, :4])
        np.testing.assert_array_equal(msg.data.ring, by_stamp[msg.stamp_ns][:, 4].astype(np.uint16))
    # Cameras: the original JPEG bytes, in time order.
    front = sorted((f for f in written["jpeg"] if "CAM_FRONT" in f), key=lambda f: int(f.rsplit("__", 1)[1][:-4]))
    assert jpegs == [written["jpeg"][f] for f in front]
    info = got["/cam_front/camera_info"][0].data
    assert (info.frame_id, info.width, info.height) == ("cam_front_optical_frame", 32, 24)
    np.testing.assert_array_equal(info.K, K)
    # Poses: map -> base_link at each sample_data's stamp; calibrated_sensor on /tf_static.
    for msg in got["/tf"]:
        (tf,) = msg.data
        assert (tf.parent_frame, tf.child_frame) == ("map", "base_link") and tf.stamp_ns == msg.stamp_ns
        np.testing.assert_allclose(tf.T_parent_child, ego_T(tf.stamp_ns // 1000), atol=1e-9)
    static = {t.child_frame: t.T_parent_child for t in got["/tf_static"][0].data}
    assert sorted(static) == ["cam_back_optical_frame", "cam_front_optical_frame", "lidar_top"]
    np.testing.assert_allclose(static["lidar_top"], se3(R_BASE_LIDAR, [0.943713, 0.0, 1.84023]), atol=1e-9)
    np.testing.assert_allclose(static["cam_front_optical_frame"][:3, :3], R_BASE_CAM["CAM_FRONT"], atol=1e-9)
    # Boxes: keyframe stamps, (w, l, h) -> (l, w, h), (w, x, y, z) -> pose, velocity from the neighbour.
    first, second = (m.data for m in got["/ground_truth/objects"])
    assert [first.stamp_ns, second.stamp_ns] == [T0_US * 1000, (T0_US + 500_000) * 1000]
    (car,) = first.boxes
    assert car.instance_id == token("inst", "car") and car.category == "vehicle.car"
    np.testing.assert_allclose(car.size, [4.6, 1.9, 1.7])
    np.testing.assert_allclose(car.T_frame_box, se3(yaw_to_rotation(0.2), [120.0, 205.0, 1.0]), atol=1e-9)
    np.testing.assert_allclose(car.velocity, [2.0, 0.0, 0.0], atol=1e-9)  # 1 m in 0.5 s
    ped = next(b for b in second.boxes if b.category == "human.pedestrian.adult")
    assert np.isnan(ped.velocity).all()  # a single annotation: unknown velocity
    sidecar = json.loads((tmp_path / "bags" / f"{SCENE}.conversion.json").read_text())
    assert sidecar["log"]["location"] == "singapore-onenorth" and sidecar["skipped"] == []


def test_missing_and_corrupt_files_are_skipped_counted_and_reported(tiny, tmp_path):
    root, written = tiny
    lidar_files = sorted(written["lidar"])
    (root / lidar_files[3]).unlink()
    (root / lidar_files[4]).write_bytes(b"\x00" * 21)  # not float32 x5 per point
    jpeg = next(f for f in sorted(written["jpeg"]) if "CAM_BACK" in f)
    (root / jpeg).write_bytes(written["jpeg"][jpeg][:100])  # truncated
    sample_data = json.loads((root / VERSION / "sample_data.json").read_text())
    odd = next(sd for sd in sample_data if sd["filename"] == sorted(f for f in written["jpeg"] if "CAM_FRONT" in f)[2])
    odd["fileformat"] = "png"
    (root / VERSION / "sample_data.json").write_text(json.dumps(sample_data))
    (report,) = convert_nuscenes(root, VERSION, tmp_path / "bags", scenes=[SCENE], storage="sqlite3", progress=False)
    assert report.counts["/lidar_top"] == 9 and report.counts["/cam_back/image_rect_compressed"] == 6
    assert report.counts["/cam_front/image_rect_compressed"] == 6 and report.counts["/tf"] == 25 - 4
    reasons = {s["file"]: s["reason"] for s in report.skipped}
    assert set(reasons) == {lidar_files[3], lidar_files[4], jpeg, odd["filename"]}
    assert "fileformat 'png'" in reasons[odd["filename"]]
    assert "FileNotFoundError" in reasons[lidar_files[3]] and "multiple of 20" in reasons[lidar_files[4]]
    assert "not a complete JPEG" in reasons[jpeg]
    meta = yaml.safe_load((tmp_path / "bags" / SCENE / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "sqlite3"
    assert len(json.loads(meta["custom_data"]["nuscenes_conversion"])["skipped"]) == 4
    assert len(json.loads((tmp_path / "bags" / f"{SCENE}.conversion.json").read_text())["skipped"]) == 4
    got, _, _ = read_all(tmp_path / "bags" / SCENE)
    assert len(got["/lidar_top"]) == 9


def test_strict_mode_raises_and_leaves_no_bag(tiny, tmp_path):
    root, written = tiny
    missing = sorted(written["lidar"])[5]
    (root / missing).unlink()
    tables = NuScenesTables(root, VERSION)
    with pytest.raises(FileNotFoundError, match=re.escape(missing.split("/")[-1])):
        convert_scene(tables, SCENE, tmp_path / "bags", strict=True, progress=False)
    assert not (tmp_path / "bags" / SCENE).exists()


def test_bad_dataroot_version_scene_and_tables(tiny, tmp_path):
    root, _ = tiny
    with pytest.raises(NuScenesError, match="is not a directory"):
        NuScenesTables(tmp_path / "nowhere", VERSION)
    with pytest.raises(NuScenesError, match=r"version 'v1.0-trainval'.*'v1.0-mini'"):
        NuScenesTables(root, "v1.0-trainval")
    with pytest.raises(NuScenesError, match=r"no scene 'scene-9999' .*\['scene-0001'\]"):
        convert_nuscenes(root, VERSION, tmp_path / "bags", scenes=["scene-9999"], progress=False)
    assert not (tmp_path / "bags").exists()  # nothing written for a typo
    (root / VERSION / "ego_pose.json").write_text("{not json")
    with pytest.raises(NuScenesError, match="ego_pose.json is not valid JSON"):
        NuScenesTables(root, VERSION)
    (root / VERSION / "ego_pose.json").unlink()
    with pytest.raises(NuScenesError, match="ego_pose.json is missing"):
        NuScenesTables(root, VERSION)


def test_cli_converts_and_bag_info_reads_the_result(tiny, tmp_path, capsys):
    root, _ = tiny
    out = tmp_path / "bags"
    assert cli.main(["convert-nuscenes", "--dataroot", str(root), "--version", VERSION, "--scene", SCENE,
                     "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "converted 1 scene(s)" in printed and "skipped 0 file(s)" in printed
    assert cli.main(["bag-info", str(out / SCENE)]) == 0
    info = capsys.readouterr().out
    lidar = next(line for line in info.splitlines() if line.startswith("/lidar_top"))
    assert lidar.split()[2:] == ["11", "20.00"]
    report_line = next(line for line in info.splitlines() if line.startswith("custom_data nuscenes_conversion: "))
    assert json.loads(report_line.split(": ", 1)[1])["skipped"] == []
    assert cli.main(["convert-nuscenes", "--dataroot", str(root), "--scene", SCENE, "--out", str(out)]) == 1
    assert "already exist" in capsys.readouterr().err


def test_nuscenes_format_data_of_another_rig(tiny, tmp_path):
    """Another rig's nuScenes-format data: its own LiDAR channel name, only the cameras the config names, no
    annotation tables (no ground truth, not an error), float microsecond timestamps (rounded to integer ns)."""
    from selfsup_motion_ros.config import load_config

    root, written = tiny
    tables = root / VERSION
    for name in ("sample_annotation", "instance", "category"):
        (tables / f"{name}.json").unlink()
    sensors = json.loads((tables / "sensor.json").read_text())
    for sensor in sensors:
        sensor["channel"] = "VELODYNE" if sensor["channel"] == "LIDAR_TOP" else sensor["channel"]
    (tables / "sensor.json").write_text(json.dumps(sensors))
    for name in ("sample", "sample_data", "ego_pose"):
        rows = json.loads((tables / f"{name}.json").read_text())
        for row in rows:
            row["timestamp"] = row["timestamp"] + 0.5  # a rig logging float microseconds (0.5: exact in a float)
        (tables / f"{name}.json").write_text(json.dumps(rows))
    topics = load_config(overrides={"topics": {"cameras": [
        {"name": "cam_front", "image_topic": "front/image/compressed", "info_topic": "front/camera_info"}]}}).topics
    with pytest.raises(NuScenesError, match=r"has no LIDAR_TOP data; its channels: \['CAM_BACK', 'CAM_FRONT', 'RADAR_FRONT', 'VELODYNE'\]"):
        convert_nuscenes(root, VERSION, tmp_path / "bags", topics=topics, progress=False)
    (report,) = convert_nuscenes(root, VERSION, tmp_path / "bags2", topics=topics, lidar_channel="VELODYNE",
                                 progress=False)
    assert not report.ground_truth and report.channels_left_out == ["CAM_BACK", "RADAR_FRONT"]
    assert report.counts == {"/tf_static": 1, "/lidar_top": 11, "/tf": 18, "/front/image/compressed": 7,
                             "/front/camera_info": 7}
    assert "no ground truth" in report.summary()
    with BagReader(tmp_path / "bags2" / SCENE, topics=topics) as reader:
        sweeps = [m for m in reader.messages() if m.topic == "/lidar_top"]
    assert [m.stamp_ns for m in sweeps] == [t * 1000 + 500 for t in written["stamps"]["LIDAR_TOP"]]
    assert {m.data.frame_id for m in sweeps} == {"velodyne"}


def test_partial_annotation_tables_are_an_error(tiny):
    root, _ = tiny
    (root / VERSION / "instance.json").unlink()
    with pytest.raises(NuScenesError, match=r"annotation table\(s\) \['sample_annotation', 'category'\] but not all"):
        NuScenesTables(root, VERSION)
