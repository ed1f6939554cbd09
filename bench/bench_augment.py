"""Cost of training augmentation per frame on one core: `python bench/bench_augment.py [--frames N] [DATA]`.

DATA: a TUM sequence folder (default ../shared/data/tum/rgbd_dataset_freiburg1_rpy). Its frames are
preprocessed once into stored network points (as a built dataset holds them); then, per frame, the
median milliseconds (wall and process CPU) of: the light rigid + colour path (augment_points, the
cached pyramid stays valid), each point-set change alone and all of them together (augment_frame,
which re-derives the input with preprocess_points), and preprocess_frame of the raw frame for
scale. The load average is printed beside the figures: a loaded machine inflates wall time.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from model.data.sources import open_source  # noqa: E402
from model.geometry.preprocess import PreprocessConfig, preprocess_frame  # noqa: E402
from model.training.augment import AugmentConfig, augment_frame, augment_points  # noqa: E402

DEFAULT = (
    Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "tum" / "rgbd_dataset_freiburg1_rpy"
)

CASES = {
    "viewpoint (0.15 m, 8 deg)": AugmentConfig(view_shift_m=0.15, view_turn_deg=8.0),
    "crop (p=1, >= 0.6 area)": AugmentConfig(crop=1.0),
    "holes (2 per frame)": AugmentConfig(holes=2.0),
    "point dropout 10 %": AugmentConfig(point_dropout=0.1),
    "depth noise x0.5": AugmentConfig(depth_noise=0.5),
    "all of them": AugmentConfig(
        view_shift_m=0.15, view_turn_deg=8.0, crop=0.5, holes=2.0, point_dropout=0.1, depth_noise=0.5,
        saturation=0.2, contrast=0.2,
    ),
}  # fmt: skip


def _timed(fn, repeats: int) -> tuple[float, float]:  # noqa: ANN001
    wall, cpu = [], []
    for _ in range(repeats):
        w, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - w)
        cpu.append(time.process_time() - c)
    return 1000 * statistics.median(wall), 1000 * statistics.median(cpu)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", nargs="?", type=Path, default=DEFAULT)
    parser.add_argument("--frames", type=int, default=8)
    args = parser.parse_args()
    source = open_source("tum", args.data)
    pre = PreprocessConfig()
    picks = np.linspace(0, len(source) - 1, args.frames).round().astype(int)
    raw = [source[int(i)] for i in picks]
    stored = [np.array(preprocess_frame(f, pre).points) for f in raw]
    print(f"load average before: {os.getloadavg()}")
    rows = [("preprocess_frame (raw RGB-D, for scale)", lambda k: preprocess_frame(raw[k], pre))]
    rows.append(
        (
            "light rigid + colour (cached pyramid)",
            lambda k: augment_points(stored[k], AugmentConfig(), np.random.default_rng(k)),
        )
    )
    for name, cfg in CASES.items():
        rows.append((name, lambda k, cfg=cfg: augment_frame(stored[k], cfg, np.random.default_rng(k), pre)))
    for name, fn in rows:
        walls, cpus = zip(*(_timed(lambda k=k, fn=fn: fn(k), 3) for k in range(len(stored))), strict=True)
        print(f"{name:<42} wall {statistics.median(walls):7.1f} ms   cpu {statistics.median(cpus):7.1f} ms")
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
