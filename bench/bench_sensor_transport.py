"""Sweeps lost between a best-effort LiDAR driver and the nodes' sensor subscriptions, per DDS transport set-up.

A publisher process plays a driver: PointCloud2 sweeps (x, y, z, intensity float32) at ``--lidar-hz`` with
SensorDataQoS (best effort, depth 5) and ``--cameras`` rgb8 images of ``--image-size`` at ``--camera-hz``, as real
drivers publish them. A subscriber process subscribes with the nodes' own ``sensor_qos`` and converts every sweep as
the nodes do (``pointcloud2_to_sweep``). Each set-up runs in a fresh pair of processes (the transport is fixed when a participant
starts) and counts sweeps lost = sent - received; the first row is Fast DDS's default (shared memory + UDPv4), the
baseline the others are compared against in the same run.

Run: ``python bench/bench_sensor_transport.py [--seconds 10] [--points 35000] [--cameras 6]`` (a few minutes).
Prints, per set-up, sweeps sent / received / lost, images received, and the mean sweep latency.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

_PROFILE = Path(__file__).resolve().parents[1] / "config" / "fastdds" / "sensor_transport.xml"
_UDP_ONLY = Path(tempfile.gettempdir()) / "sensor_transport_udp_only.xml"  # written by main from _PROFILE
# name -> (environment for both processes, subscription reliability, subscription depth)
SETUPS = {
    "default (SHM + UDPv4), reliable sub": ({}, "reliable", 10),
    "default (SHM + UDPv4)": ({}, "best_effort", 10),
    "UDPv4 only": ({"FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}, "best_effort", 10),
    "LARGE_DATA (SHM + TCP)": ({"FASTDDS_BUILTIN_TRANSPORTS": "LARGE_DATA"}, "best_effort", 10),
    "config/fastdds/sensor_transport.xml": ({"FASTRTPS_DEFAULT_PROFILES_FILE": str(_PROFILE)}, "best_effort", 10),
    "the profile without shared memory (UDPv4, 4 MB buffers)":
        ({"FASTRTPS_DEFAULT_PROFILES_FILE": str(_UDP_ONLY)}, "best_effort", 10),
}
_PROFILE_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
# A sample published before its reader is matched is lost to it: the driver waits for the match (at most
# _MATCH_TIMEOUT_S), then _SETTLE_S more, since the reader's side matches a moment after the writer's.
_MATCH_TIMEOUT_S = 60.0
_SETTLE_S = 1.0


def publish(args: argparse.Namespace) -> None:
    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import Image, PointCloud2

    from selfsup_motion_ros.adapters.msg_types import rclpy_message_types
    from selfsup_motion_ros.adapters.pointcloud2 import array_to_pointcloud2

    rclpy.init()
    node = rclpy.create_node("driver")
    types = rclpy_message_types()
    lidar = node.create_publisher(PointCloud2, "/lidar_top", qos_profile_sensor_data)
    cameras = [node.create_publisher(Image, f"/camera_{k}/image", qos_profile_sensor_data) for k in range(args.cameras)]
    rng = np.random.default_rng(0)
    points = rng.normal(0, 20, (args.points, 4)).astype(np.float32)
    width, height = args.image_size
    image = Image(height=height, width=width, encoding="rgb8", step=3 * width,
                  data=rng.integers(0, 255, 3 * width * height, dtype=np.uint8).tobytes())
    deadline = time.monotonic() + _MATCH_TIMEOUT_S
    while lidar.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(_SETTLE_S)
    start = time.monotonic()
    sent = images = 0
    next_image = 0.0
    while sent < int(args.seconds * args.lidar_hz):
        due = start + sent / args.lidar_hz
        time.sleep(max(0.0, due - time.monotonic()))
        msg = array_to_pointcloud2(points, stamp_ns=time.time_ns(), frame_id="lidar_top", types=types)
        lidar.publish(msg)
        sent += 1
        if time.monotonic() - start >= next_image:
            for pub in cameras:
                image.header.stamp = msg.header.stamp
                pub.publish(image)
                images += 1
            next_image += 1.0 / args.camera_hz
    time.sleep(1.0)  # let the last samples arrive before the writer goes away
    print(json.dumps({"sent": sent, "images_sent": images}), flush=True)
    node.destroy_node()
    rclpy.shutdown()


def subscribe(args: argparse.Namespace) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import Image, PointCloud2

    from selfsup_motion_ros.adapters.pointcloud2 import pointcloud2_to_sweep
    from selfsup_motion_ros.nodes.ros_types import sensor_qos

    rclpy.init()
    node = rclpy.create_node("listener")
    qos = sensor_qos(args.reliability)
    qos.depth = args.depth
    counts = {"received": 0, "images": 0}
    latencies = []
    last_sweep = [None]  # monotonic time of the newest sweep

    def on_sweep(msg) -> None:
        sweep = pointcloud2_to_sweep(msg)
        latencies.append((time.time_ns() - sweep.stamp_ns) * 1e-6)
        counts["received"] += 1
        last_sweep[0] = time.monotonic()

    def on_image(msg) -> None:
        counts["images"] += 1

    node.create_subscription(PointCloud2, "/lidar_top", on_sweep, qos)
    for k in range(args.cameras):
        node.create_subscription(Image, f"/camera_{k}/image", on_image, qos)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    # Until every sweep came, or 3 s passed without one after the first (the rest are lost), or the driver never
    # started sending.
    expected = int(args.seconds * args.lidar_hz)
    deadline = time.monotonic() + _MATCH_TIMEOUT_S + _SETTLE_S + args.seconds + 3.0
    while counts["received"] < expected and time.monotonic() < deadline and \
            (last_sweep[0] is None or time.monotonic() - last_sweep[0] < 3.0):
        executor.spin_once(timeout_sec=0.05)
    tail = time.monotonic() + 0.5  # the images sent with the last sweep
    while time.monotonic() < tail:
        executor.spin_once(timeout_sec=0.05)
    print(json.dumps({**counts, "latency_ms": float(np.mean(latencies)) if latencies else None}), flush=True)
    node.destroy_node()
    rclpy.shutdown()


def run_setup(args: argparse.Namespace, env_extra: dict, reliability: str, depth: int) -> dict:
    """One publisher and one subscriber process under ``env_extra``; their counts."""
    # Only the set-up's own profile: the project's one (scripts/env.sh sets it) would turn the baselines into it.
    env = {k: v for k, v in os.environ.items() if k not in _PROFILE_VARIABLES}
    env.update(env_extra)
    common = [sys.executable, __file__, "--seconds", str(args.seconds), "--points", str(args.points),
              "--cameras", str(args.cameras), "--image-size", *map(str, args.image_size),
              "--lidar-hz", str(args.lidar_hz), "--camera-hz", str(args.camera_hz)]
    # Both are fresh interpreters started from this one, which never loads rclpy or torch (nothing here forks threads).
    sub = subprocess.Popen(common + ["--role", "subscribe", "--reliability", reliability, "--depth", str(depth)],
                           env=env, stdout=subprocess.PIPE, text=True)
    pub = subprocess.Popen(common + ["--role", "publish"], env=env, stdout=subprocess.PIPE, text=True)
    timeout = _MATCH_TIMEOUT_S + _SETTLE_S + args.seconds + 60
    pub_out, _ = pub.communicate(timeout=timeout)
    sub_out, _ = sub.communicate(timeout=timeout)
    if pub.returncode or sub.returncode:
        raise RuntimeError(f"publisher exited {pub.returncode}, subscriber {sub.returncode}")
    return {**json.loads(pub_out.strip().splitlines()[-1]), **json.loads(sub_out.strip().splitlines()[-1])}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="publishing time per set-up [s]")
    parser.add_argument("--points", type=int, default=35_000, help="points per sweep (nuScenes: ~35k, 64-beam: ~120k)")
    parser.add_argument("--lidar-hz", type=float, default=20.0)
    parser.add_argument("--cameras", type=int, default=6)
    parser.add_argument("--image-size", type=int, nargs=2, default=(800, 450), metavar=("W", "H"))
    parser.add_argument("--camera-hz", type=float, default=12.0)
    parser.add_argument("--setups", nargs="*", choices=sorted(SETUPS), help="default: all")
    parser.add_argument("--role", choices=("publish", "subscribe"), help=argparse.SUPPRESS)
    parser.add_argument("--reliability", default="best_effort", help=argparse.SUPPRESS)
    parser.add_argument("--depth", type=int, default=10, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.role == "publish":
        return publish(args)
    if args.role == "subscribe":
        return subscribe(args)

    from selfsup_motion_ros.core.cpu import describe_cpu

    profile = _PROFILE.read_text()
    shm = "        <transport_id>sensor_shm</transport_id>\n"
    if shm not in profile:
        raise ValueError(f"{_PROFILE} no longer lists the sensor_shm transport as this benchmark expects")
    _UDP_ONLY.write_text(profile.replace(shm, "", 1))

    print(f"CPU: {describe_cpu()}; {args.points} points/sweep ({args.points * 16 / 1e6:.2f} MB) at {args.lidar_hz} Hz, "
          f"{args.cameras} x {args.image_size[0]}x{args.image_size[1]} rgb8 at {args.camera_hz} Hz, "
          f"{args.seconds} s per set-up, best-effort (SensorDataQoS) publisher")
    print(f"{'set-up':40s} {'sent':>5s} {'recv':>5s} {'lost':>5s} {'lost %':>7s} {'images':>11s} {'latency':>9s}")
    for name in args.setups or SETUPS:
        env_extra, reliability, depth = SETUPS[name]
        r = run_setup(args, env_extra, reliability, depth)
        lost = r["sent"] - r["received"]
        latency = f"{r['latency_ms']:.1f} ms" if r["latency_ms"] is not None else "-"
        print(f"{name:40s} {r['sent']:5d} {r['received']:5d} {lost:5d} {100 * lost / r['sent']:6.1f}% "
              f"{r['images']:5d}/{r['images_sent']:<5d} {latency:>9s}", flush=True)


if __name__ == "__main__":
    main()
