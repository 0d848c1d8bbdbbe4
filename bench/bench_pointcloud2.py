"""PointCloud2 <-> numpy: the adapters against a naive per-point conversion, both directions, 35k points.

Run: ``python bench/bench_pointcloud2.py [--points 35000] [--repeats 20] [--flavour rosbags|rclpy]``.
Prints the median time of each method and the speed-up of ours over the per-point baseline, measured in this run.
"""

from __future__ import annotations

import argparse
import math
import struct
import time

import numpy as np

from selfsup_motion_ros.adapters.msg_types import MessageTypes, rclpy_message_types, rosbags_message_types
from selfsup_motion_ros.adapters.pointcloud2 import array_to_pointcloud2, pointcloud2_to_array


def naive_to_array(msg) -> np.ndarray:
    """Baseline reader: struct.unpack_from per point and field (what a hand-rolled read_points loop does)."""
    offsets = {f.name: f.offset for f in msg.fields}
    order = ">" if msg.is_bigendian else "<"
    data = bytes(msg.data)
    rows = []
    for k in range(msg.width * msg.height):
        base = (k // msg.width) * msg.row_step + (k % msg.width) * msg.point_step
        row = [struct.unpack_from(order + "f", data, base + offsets[n])[0] for n in ("x", "y", "z", "intensity")]
        if math.isfinite(row[0]) and math.isfinite(row[1]) and math.isfinite(row[2]):
            rows.append(row)
    return np.array(rows, dtype=np.float32)


def naive_to_pointcloud2(points: np.ndarray, *, stamp_ns: int, frame_id: str, types: MessageTypes):
    """Baseline writer: struct.pack_into per point."""
    data = bytearray(16 * len(points))
    for k, (x, y, z, i) in enumerate(points.tolist()):
        struct.pack_into("<ffff", data, 16 * k, x, y, z, i)
    fields = [types.new(types.PointField, name=n, offset=4 * j, datatype=7, count=1)
              for j, n in enumerate(("x", "y", "z", "intensity"))]
    return types.new(types.PointCloud2, header=types.header(stamp_ns=stamp_ns, frame_id=frame_id), height=1,
                     width=len(points), fields=fields, is_bigendian=False, point_step=16, row_step=16 * len(points),
                     data=types.uint8_array(bytes(data)), is_dense=True)


def median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=35_000)
    parser.add_argument("--repeats", type=int, default=20, help="timed runs of ours (the baseline gets 3)")
    parser.add_argument("--flavour", choices=("rosbags", "rclpy"), default="rosbags")
    args = parser.parse_args()
    if args.flavour == "rclpy":
        types = rclpy_message_types()
    else:
        from rosbags.typesys import Stores, get_typestore
        types = rosbags_message_types(get_typestore(Stores.ROS2_JAZZY))
    points = np.random.default_rng(0).normal(scale=20.0, size=(args.points, 4)).astype(np.float32)
    msg = array_to_pointcloud2(points, stamp_ns=1, frame_id="lidar_top", types=types)
    if not np.array_equal(naive_to_array(msg), pointcloud2_to_array(msg)):
        raise SystemExit("baseline and adapter disagree")

    results = {
        "PointCloud2 -> array": (median_ms(lambda: pointcloud2_to_array(msg), args.repeats),
                                 median_ms(lambda: naive_to_array(msg), 3)),
        "array -> PointCloud2": (
            median_ms(lambda: array_to_pointcloud2(points, stamp_ns=1, frame_id="l", types=types), args.repeats),
            median_ms(lambda: naive_to_pointcloud2(points, stamp_ns=1, frame_id="l", types=types), 3)),
    }
    print(f"{args.points} points, {args.flavour} messages, median of {args.repeats} (ours) / 3 (per-point) runs")
    for name, (ours, naive) in results.items():
        print(f"{name:22s} ours {ours:8.3f} ms   per-point {naive:9.1f} ms   speed-up x{naive / ours:.0f}")


if __name__ == "__main__":
    main()
