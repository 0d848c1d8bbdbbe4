"""Which part of the pseudo labels costs the learning: a copy of a prepared data set (selfsup-motion dataset) whose
pseudo labels take one part from the oracle labels of the same windows, to train on with ``train.labels=pseudo``:

- ``masks``: every loss frame's static / dynamic / unlabelled state is the oracle's (the pieces stay pseudo);
- ``pieces``: frame 0's rigid pieces are the oracle's moving objects (the masks stay pseudo);
- ``false-dynamic`` / ``false-static``: only the points the pseudo masks call dynamic and the oracle static (or
  the other way) take the oracle's state; ``both``: both kinds; ``unlabelled``: only the points the pseudo masks
  leave unlabelled (no camera, conflicting cameras) take it.

    python scripts/oracle_parts.py runs/dataset-rig-c runs/dataset-rig-c-masks --take masks
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
from tqdm import tqdm

from selfsup_motion_ros.labels.mask import DYNAMIC, IGNORE, STATIC
from selfsup_motion_ros.training.samples import SampleShard, TrainingSample

PARTS = ("masks", "pieces", "false-dynamic", "false-static", "both", "unlabelled")


def _mask(pseudo: np.ndarray, oracle: np.ndarray, take: str) -> np.ndarray:
    """(N,) int8 pseudo mask with the points of ``take`` set to the oracle's state."""
    false_dynamic = (pseudo == DYNAMIC) & (oracle == STATIC)
    false_static = (pseudo == STATIC) & (oracle == DYNAMIC)
    replace = {"masks": np.ones(len(pseudo), bool), "false-dynamic": false_dynamic, "false-static": false_static,
               "both": false_dynamic | false_static, "unlabelled": pseudo == IGNORE}[take]
    return np.where(replace, oracle, pseudo).astype(np.int8)


def with_oracle_part(sample: TrainingSample, take: str) -> TrainingSample:
    """``sample`` whose pseudo labels take the part ``take`` (``PARTS``) from its oracle labels."""
    if take not in PARTS:
        raise ValueError(f"take must be one of {PARTS}, got {take!r}")
    window = sample.window
    if take == "pieces":
        window = dataclasses.replace(window, pieces=sample.oracle_pieces)
    else:
        window = dataclasses.replace(window, frame_masks=[
            _mask(p, o, take) for p, o in zip(window.frame_masks, sample.oracle_masks, strict=True)])
    return dataclasses.replace(sample, window=window, key=None)  # key None: no registration cached for the old masks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("data", type=Path, help="a prepared data set (its shards/)")
    parser.add_argument("out", type=Path, help="the new data set's directory")
    parser.add_argument("--take", choices=PARTS, required=True)
    args = parser.parse_args()
    shards = sorted((args.data / "shards").glob("*.npz"))
    if not shards:
        parser.error(f"no shards in {args.data / 'shards'}")
    if args.out.resolve() == args.data.resolve():
        parser.error(f"out must be another directory than data ({args.data}): its shards would be overwritten")
    (args.out / "shards").mkdir(parents=True, exist_ok=True)
    for path in tqdm(shards, unit="shard"):
        shard = SampleShard(path)
        try:
            samples = [with_oracle_part(shard[i], args.take) for i in range(len(shard))]
        finally:
            shard.close()
        SampleShard.write(args.out / "shards" / path.name, samples, info={"from": str(path), "oracle_part": args.take})


if __name__ == "__main__":
    main()
