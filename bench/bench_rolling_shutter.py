"""What a rolling-shutter image costs the simulator: ``sim.realism.render_rolling_shutter`` with each band rendering
only its rows (``Camera.band``) against the whole image rendered once per band and cropped (the way before), the
same bands and times, round-robin, on the realism preset's rig; a global-shutter render for scale.

Prints each p50 per image, the ratio of the band renders to the cropped whole renders, and the CPU.

    python bench/bench_rolling_shutter.py [--bands 64] [--frames 4] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from selfsup_motion_ros.config import load_config
from selfsup_motion_ros.core.cpu import describe_cpu
from selfsup_motion_ros.sim.realism import render_rolling_shutter, shutter_bands
from selfsup_motion_ros.sim.rig import Rig
from selfsup_motion_ros.sim.scene import _init_worker, generate_world


def cropped_whole_renders(camera, world, t: float, *, readout_s: float, bands: int) -> np.ndarray:
    """The baseline: every band's rows cut from a whole image rendered at the band's time."""
    image = np.empty((camera.height, camera.width, 3), np.uint8)
    for top, bottom, exposure in shutter_bands(camera.height, t, readout_s=readout_s, bands=bands):
        image[top:bottom] = camera.render(world, exposure, buffers=False).image[top:bottom]
    return image


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bands", type=int, default=64, help="bands of a rolling-shutter image")
    parser.add_argument("--frames", type=int, default=4, help="scene times rendered")
    parser.add_argument("--repeats", type=int, default=3, help="round-robin passes")
    args = parser.parse_args()
    config = load_config(presets=["realism"]).sim
    world, rig = generate_world(config, seed=101, duration_s=4.0), Rig(config)
    _init_worker(world, rig)
    camera = rig.cameras[config.cameras[0].name]
    readout = config.realism.rolling_shutter
    paths = {
        "global shutter, one render": lambda t: camera.render(world, t, buffers=False).image,
        "bands of rows": lambda t: render_rolling_shutter(camera, world, t, readout_s=readout, bands=args.bands),
        "whole renders cropped": lambda t: cropped_whole_renders(camera, world, t, readout_s=readout,
                                                                 bands=args.bands),
    }
    times = {name: [] for name in paths}
    for name, render in paths.items():  # warm-up: band cameras made, caches filled
        render(0.5)
    same = []
    for _ in range(args.repeats):
        for k in range(args.frames):
            t = 1.0 + 0.5 * k
            images = {}
            for name, render in paths.items():
                start = time.perf_counter()
                images[name] = render(t)
                times[name].append(time.perf_counter() - start)
            same.append(np.mean(images["bands of rows"] == images["whole renders cropped"]))
    print(f"CPU: {describe_cpu()}")
    print(f"{config.resolution[0]} x {config.resolution[1]}, {args.bands} bands of a {readout * 1e3:.0f} ms readout, "
          f"{args.frames} times x {args.repeats} passes")
    p50 = {name: statistics.median(values) * 1e3 for name, values in times.items()}
    for name, value in p50.items():
        print(f"  {name:28s} p50 {value:8.1f} ms")
    print(f"bands of rows / whole renders cropped: x{p50['whole renders cropped'] / p50['bands of rows']:.2f} faster; "
          f"the same pixel values in {100 * min(same):.2f} % of the image or more")


if __name__ == "__main__":
    main()
